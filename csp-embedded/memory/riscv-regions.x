/* riscv-rt's regions on a FLASH + RAM part: code and constants in FLASH, the rest in RAM, the
   stack at the top of RAM growing down towards .bss. */
REGION_ALIAS("REGION_TEXT", FLASH);
REGION_ALIAS("REGION_RODATA", FLASH);
REGION_ALIAS("REGION_DATA", RAM);
REGION_ALIAS("REGION_BSS", RAM);
REGION_ALIAS("REGION_HEAP", RAM);
REGION_ALIAS("REGION_STACK", RAM);
/* The bottom of the stack, as cortex-m-rt names it, for src/stack.rs: the end of .bss and the
   (empty) heap, where riscv-rt's stack region starts. */
_stack_end = __estack;
