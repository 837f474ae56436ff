/* QEMU mps2-an505 with its whole memory, Secure aliases: 4 MiB SSRAM1 at 0x10000000 (code),
   SSRAM2 and SSRAM3 at 0x38000000 and 0x38200000 (4 MiB of data, contiguous). For `report` and
   banks too large for the capped part, as memory/mps2-an386-full.x. */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 4M
  RAM   : ORIGIN = 0x38000000, LENGTH = 4M
}
