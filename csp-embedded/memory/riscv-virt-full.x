/* QEMU riscv32 `virt` with 8 MiB of its DRAM: 4 MiB for code at 0x80000000, 4 MiB of RAM after
   it. For `report` and banks too large for the capped part, as memory/mps2-an386-full.x. */
MEMORY
{
  FLASH : ORIGIN = 0x80000000, LENGTH = 4M
  RAM   : ORIGIN = 0x80400000, LENGTH = 4M
}
INCLUDE riscv-regions.x
