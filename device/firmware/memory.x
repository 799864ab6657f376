/* STM32G431RB: 128 KiB flash, 32 KiB SRAM. The last 24 KiB of flash (12 pages of 2 KiB)
   hold the parameter storage: a log per group, the usage statistics on six pages for their
   wear (device::storage::pages; see NVM_OFFSET). */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 104K
  NVM   : ORIGIN = 0x0801A000, LENGTH = 24K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
