/* ${doc} (dense, column-major); 0 on success */
int ${function}_eval(${params});
