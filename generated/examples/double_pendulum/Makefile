# Builds the example double_pendulum_demo with no Python (written by dmech from solvers/native/templates/Makefile.in).
CC ?= cc
CFLAGS ?= -O2

double_pendulum_demo: main.c double_pendulum.c double_pendulum_run.c double_pendulum_api.c double_pendulum.h double_pendulum_api.h dmech_abi.h
	$(CC) $(CFLAGS) -o $@ main.c double_pendulum.c double_pendulum_run.c double_pendulum_api.c -lm

clean:
	rm -f double_pendulum_demo
