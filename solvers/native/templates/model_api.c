/* Plain wrappers of the generated functions (written by dmech). */
#include <stdlib.h>
#include "${name}_api.h"

${wrappers}
