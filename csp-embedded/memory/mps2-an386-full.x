/* QEMU mps2-an386 with its whole memory (QEMU hw/arm/mps2.c, AN385/AN386 map):
   0x00000000..0x003fffff ZBT SSRAM1 (code), 0x20000000..0x203fffff ZBT SSRAM2/3 (data), the
   same on AN385 (Cortex-M3) and AN500 (Cortex-M7).
   The `report` binary links this way: its PEARL-sized baseline (183k f32 weights, 730 KB) does
   not fit a microcontroller, which is the point of the comparison. So do the firmware and its
   on-target tests for an embedded bank too large for the capped part (a barely trained, dense
   exported bank). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
