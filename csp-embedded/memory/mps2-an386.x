/* QEMU mps2-an386 (Cortex-M4F), capped to a realistic part: 256 KiB of flash, 64 KiB of RAM.
   The board has 4 MiB of ZBT SSRAM1 at 0x00000000 (code) and 4 MiB of SSRAM2/3 at 0x20000000
   (data); the caps make a firmware that overgrows a real microcontroller fail to link. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
