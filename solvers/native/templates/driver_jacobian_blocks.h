/* the Jacobian as ${njac} generated functions of column blocks (casadi_real = double,
   casadi_int = long long int, as generated) */
${prototypes}#define DMECH_NJAC ${njac}
#define DMECH_JAC_FUNCS {${functions}}
#define DMECH_JAC_WORKS {${works}}
#define DMECH_JAC_COLS {${columns}}
