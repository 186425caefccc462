#!/bin/bash
# usage: run.sh LABEL DIM R METHOD T_END [CFL_MAX] -- single thread, pinned to core 1, niced
cd /tmp/peer
OMP_NUM_THREADS=1 LD_PRELOAD=libGLdispatch.so.0 taskset -c 1 nice -n 19 venv/bin/python run_case.py "$@" > logs/$1.log 2>&1
