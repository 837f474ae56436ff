/* QEMU `microbit` (BBC micro:bit v1, nRF51822-QFAA, Cortex-M0): 256 KiB of flash at 0x00000000
   and 16 KiB of RAM at 0x20000000, the part's own memory (QEMU hw/arm/nrf51_soc.c). The inference
   firmware links this way; with `mps2-full`, memory/nrf51-microbit-32k.x. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
