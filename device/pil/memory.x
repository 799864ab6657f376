/* The PIL image on QEMU's mps2-an386 (Cortex-M4F, AN386): code in SSRAM1 at 0, data in
   SSRAM2/3 at 0x20000000. The regions are held to the STM32G431's budget (100 KiB of code,
   32 KiB of SRAM) so that the image's figures are the real board's. Outside them, in the
   same SSRAM (board.rs): the parameter store's 28 KiB at 0x20100000, NOR flash semantics,
   kept across a watchdog reset as flash is, and the reset record after it. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 100K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
