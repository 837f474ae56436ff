/* QEMU mps2-an386 (Cortex-M4F), capped to a realistic part: 256 KiB of flash, 64 KiB of RAM.
   The board has 4 MiB of ZBT SSRAM1 at 0x00000000 (code) and 4 MiB of SSRAM2/3 at 0x20000000
   (data); the caps make a firmware that overgrows a real microcontroller fail to link.
   mps2-an385 (Cortex-M3) and mps2-an500 (Cortex-M7) have the same map, so thumbv7m-none-eabi
   and the M7 run link this way too. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
