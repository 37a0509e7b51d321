/*
 * startup.c -- minimal Cortex-M startup for the target image (linked with -nostartfiles).
 *
 * Vector table (initial stack pointer, reset and fault handlers), and a reset handler that copies
 * .data from flash, zeroes .bss, grants full access to the FPU (CPACR cp10/cp11) and then waits.
 * No heap: the linker script defines no heap region and nothing here provides _sbrk.
 *
 * The emulator (codegen/target.py) loads the image and calls emu_startup(), the part of the reset
 * handler that returns, before calling the harness entries (emu_harness.c).
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

void emu_startup(void);
void Reset_Handler(void);
void Default_Handler(void);

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

void emu_startup(void)
{
    const uint32_t *src = &_sidata;
    uint32_t *dst = &_sdata;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    SCB_CPACR |= (0xFu << 20); /* cp10, cp11: full access */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
}

void Reset_Handler(void)
{
    emu_startup();
    for (;;) {
        __asm__ volatile("wfi");
    }
}

void Default_Handler(void)
{
    for (;;) {
        __asm__ volatile("bkpt #0");
    }
}

/* Cortex-M7 core exceptions (the device interrupts are not used by the harness). */
typedef void (*vector)(void);
__attribute__((used, section(".isr_vector")))
const vector vector_table[16] = {
    (vector)(uintptr_t)&_estack, /* initial stack pointer */
    Reset_Handler,
    Default_Handler, /* NMI */
    Default_Handler, /* HardFault */
    Default_Handler, /* MemManage */
    Default_Handler, /* BusFault */
    Default_Handler, /* UsageFault */
    0, 0, 0, 0,
    Default_Handler, /* SVCall */
    Default_Handler, /* DebugMonitor */
    0,
    Default_Handler, /* PendSV */
    Default_Handler, /* SysTick */
};
