#!/bin/bash
# usage: time.sh LABEL DIM R METHOD T_END [CFL_MAX] -- the peer timed: OpenMP on both cores,
# not pinned or niced, threads spinning between parallel regions (OMP_WAIT_POLICY=active was
# its faster setting on this VM: DFSPH 2D 5k 5.70 ms per step against 6.67 with the default)
cd /tmp/peer
OMP_NUM_THREADS=2 OMP_WAIT_POLICY=active LD_PRELOAD=libGLdispatch.so.0 venv/bin/python run_case.py "$@" > logs/$1.log 2>&1
grep SUMMARY logs/$1.log | python3 -c "
import sys, json
s = json.loads(sys.stdin.read()[8:])
print('$1', 'steps', s['steps'], 'wall_sim %.2f' % s['wall_s_sim'], 'ms/step %.2f' % (1000 * s['wall_s_sim'] / s['steps']),
      'dt %.2e' % s['dt_mean'], 'it %.2f' % s['iters_mean'], 'comp %.3f/%.2f' % (s['mean_comp_pct_stepavg'], s['max_comp_pct_stepavg']),
      'pst/s %.2fM' % (s['n_fluid'] * s['steps'] / s['wall_s_sim'] / 1e6), s['diverged'])"
