/* STM32G431RB: 128 KiB flash, 32 KiB SRAM. The last 28 KiB of flash (14 pages of 2 KiB)
   hold the parameter storage: a log per group, the usage statistics on six pages for their
   wear, the unit's calibration on two (device::storage::pages; see NVM_OFFSET). */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 100K
  NVM   : ORIGIN = 0x08019000, LENGTH = 28K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
