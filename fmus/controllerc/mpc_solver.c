/*
 * The casadi-generated MPC step (mpc_step.c), compiled through this file so that
 * exactly one warning class can be silenced for generated code only: its unused
 * printing helpers have unused parameters (-Wunused-parameter). Everything else
 * of -Wall -Wextra -pedantic applies to it unchanged.
 */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
#include "mpc_step.c"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
