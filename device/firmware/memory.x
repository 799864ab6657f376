/* STM32G431RB: 128 KiB flash, 32 KiB SRAM. The last 16 KiB of flash (8 pages of 2 KiB)
   hold the parameter storage: 4 groups x 2 banks, one page per bank (see NVM_OFFSET). */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 112K
  NVM   : ORIGIN = 0x0801C000, LENGTH = 16K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
