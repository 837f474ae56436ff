/* QEMU mps2-an505 (Cortex-M33 with FPU, TrustZone), capped to a realistic part: 256 KiB of flash,
   64 KiB of RAM. The core boots Secure with its vector table at 0x10000000 (the Secure alias of
   the 4 MiB SSRAM1); the 2+2 MiB SSRAM2/3 have their Secure alias at 0x38000000. */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 256K
  RAM   : ORIGIN = 0x38000000, LENGTH = 64K
}
