/* QEMU `microbit` with the nRF51822's 32 KiB RAM variant (QFAC): 256 KiB of flash at 0x00000000,
   32 KiB of RAM at 0x20000000. The runner sets the SoC's RAM with
   `-global nrf51-soc.sram-size=32768`. thumbv6m-none-eabi links this way with `mps2-full`: for
   the on-target tests of the larger banks (three banks of statics, up to 6.3 KB each, and a few
   KB of stack) and for `report`. The inference firmware fits the 16 KiB part. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
}
