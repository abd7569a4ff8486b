#define DMECH_RTOL ${rtol}
#define DMECH_KEEP_JAC ${keep_jacobian}
#define DMECH_RES_JAC ${residual_jacobian}
${jacobian_blocks}
