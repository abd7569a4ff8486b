/* ${name}: sizes, the stepping driver and plain wrappers of the generated functions (written by dmech). */
#ifndef ${NAME}_API_H
#define ${NAME}_API_H
#include "${name}.h"
#ifdef __cplusplus
extern "C" {
#endif
#define ${NAME}_NX ${nx}
#define ${NAME}_NZ ${nz}
#define ${NAME}_NU ${nu}
#define ${NAME}_NP ${np}
#define ${NAME}_ND ${nd}
#define ${NAME}_NINV ${ninv}
#define ${NAME}_NCONS ${ncons}
#define ${NAME}_TOL ${tol}
#define ${NAME}_MAX_ITER ${max_iter}
/* |initial-data residual| above which the initial data are off the constraint set */
#define ${NAME}_CONS_TOL ${cons_tol}

#define ${NAME}_CARRY ${carry}
/* what ${name}_run returns when every step met tol, and when it could not allocate its work arrays */
#define ${NAME}_RUN_OK (${run_ok})
#define ${NAME}_NO_MEMORY (${no_memory})

/* the whole run: -1 when every step met tol, -2 out of memory, else the first failed step k
   (NIT[k] = -code, a failure code of dmech_abi.h) */
${run}
/* the same, continuing a run: E (${NAME}_CARRY doubles, zero before the first call) carries what one
   step hands the next (the Newton predictor's correction, kept Newton factors), so a run
   continued in calls from the last state and guess is bit-identical to one call */
${run_carry}
/* the same, evaluating the invariants only at steps first, first + every, ... (a run that
   keeps every every-th step need not evaluate the others) */
${run_every}

${wrappers}
#ifdef __cplusplus
}
#endif
#endif
