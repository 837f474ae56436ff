/* STM32F405RG (STM32F405RGTx): 1 MiB flash at 0x08000000, 128 KiB SRAM1+SRAM2 at 0x20000000.
   (The 64 KiB CCM RAM at 0x10000000 is left unused.) QEMU's `netduinoplus2` emulates this part.
   Another chip: copy this file, set its flash and RAM, and add a feature in build.rs. */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
