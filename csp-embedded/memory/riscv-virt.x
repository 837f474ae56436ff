/* QEMU riscv32 `virt` (RV32IMAC), capped to a realistic part: 256 KiB for code and read-only
   data and 64 KiB of RAM, both in the board's DRAM at 0x80000000, where QEMU (`-bios none`)
   jumps after reset. riscv-rt's link.x includes this file (feature `memory`). */
MEMORY
{
  FLASH : ORIGIN = 0x80000000, LENGTH = 256K
  RAM   : ORIGIN = 0x80040000, LENGTH = 64K
}
INCLUDE riscv-regions.x
