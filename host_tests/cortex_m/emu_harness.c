/*
 * emu_harness.c -- bare-metal harness around the generated components, for the emulator
 * (codegen/target.py) and as a template for a flight-controller integration.
 *
 * Every buffer is a static object with a fixed symbol name: the emulator writes the inputs into
 * them, calls one of the entry functions below (ordinary AAPCS functions, no arguments) and reads
 * the outputs back.  No heap, no stdio, no argument passing: the symbol table is the interface.
 *
 *   emu_kf_init()   emu_kf_status = sp_kf_init(&emu_kf_state, NULL)
 *   emu_kf()        emu_kf_status = sp_kf_step(&emu_kf_state, &emu_kf_work, emu_kf_dt, emu_kf_u,
 *                                              emu_kf_y, emu_kf_mask)
 *   emu_mpc_init()  emu_mpc_status = sp_mpc_init(&emu_mpc_mem)
 *   emu_mpc()       emu_mpc_status = sp_mpc_solve(&emu_mpc_mem, &emu_mpc_work, emu_mpc_x,
 *                                                 emu_mpc_u_last, emu_mpc_ref, &emu_mpc_out)
 *   emu_plan()      emu_plan_status = sp_plan_solve(&emu_plan_work, emu_plan_xi0, emu_plan_wp,
 *                                                   emu_plan_n_wp, &emu_plan_out)
 *
 * The filter state and the MPC memory persist between calls (as on the vehicle), so a recorded
 * sequence of steps runs warm-started exactly like the host build.
 */
#include "sp_kf.h"
#include "sp_mpc.h"
#include "sp_plan.h"

#define EMU_ALIGN __attribute__((aligned(8)))

/* ---- Kalman filter ---------------------------------------------------------------------- */
EMU_ALIGN sp_kf_state emu_kf_state;
EMU_ALIGN sp_kf_workspace emu_kf_work;
EMU_ALIGN sp_kf_real emu_kf_u[SP_KF_NU];
EMU_ALIGN sp_kf_real emu_kf_y[SP_KF_NY];
sp_kf_real emu_kf_dt;
unsigned int emu_kf_mask;
int emu_kf_status;

void emu_kf_init(void);
void emu_kf(void);

void emu_kf_init(void)
{
    emu_kf_status = sp_kf_init(&emu_kf_state, 0);
}

void emu_kf(void)
{
    emu_kf_status = sp_kf_step(&emu_kf_state, &emu_kf_work, emu_kf_dt, emu_kf_u, emu_kf_y, emu_kf_mask);
}

/* ---- MPC ---------------------------------------------------------------------------------- */
EMU_ALIGN sp_mpc_memory emu_mpc_mem;
EMU_ALIGN sp_mpc_workspace emu_mpc_work;
EMU_ALIGN sp_mpc_output emu_mpc_out;
EMU_ALIGN sp_mpc_real emu_mpc_x[SP_MPC_NX];
EMU_ALIGN sp_mpc_real emu_mpc_u_last[SP_MPC_NU];
EMU_ALIGN sp_mpc_real emu_mpc_ref[SP_MPC_N * SP_MPC_NYT];
int emu_mpc_status;

void emu_mpc_init(void);
void emu_mpc(void);

void emu_mpc_init(void)
{
    emu_mpc_status = sp_mpc_init(&emu_mpc_mem);
}

void emu_mpc(void)
{
    emu_mpc_status = sp_mpc_solve(&emu_mpc_mem, &emu_mpc_work, emu_mpc_x, emu_mpc_u_last, emu_mpc_ref,
                                  &emu_mpc_out);
}

/* ---- planner ------------------------------------------------------------------------------ */
EMU_ALIGN sp_plan_workspace emu_plan_work;
EMU_ALIGN sp_plan_output emu_plan_out;
EMU_ALIGN sp_plan_real emu_plan_xi0[SP_PLAN_NXA];
EMU_ALIGN sp_plan_real emu_plan_wp[SP_PLAN_MAX_WP * 4];
int emu_plan_n_wp;
int emu_plan_status;

void emu_plan(void);

void emu_plan(void)
{
    emu_plan_status = sp_plan_solve(&emu_plan_work, emu_plan_xi0, emu_plan_wp, emu_plan_n_wp, &emu_plan_out);
}

/* ---- entry table -------------------------------------------------------------------------- */
/* Kept by the linker script (KEEP(*(.emu_entries))): with --gc-sections it is what keeps the
 * entry functions, and everything they call, in the image.  The emulator looks the functions up
 * by name in the symbol table. */
typedef void (*emu_entry)(void);
__attribute__((used, section(".emu_entries")))
const emu_entry emu_entry_table[] = {emu_kf_init, emu_kf, emu_mpc_init, emu_mpc, emu_plan};
