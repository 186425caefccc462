"""Run one SPlisHSPlasH 2.19 dam-break case from Python and record per-step density error.

usage: [EXTRA='{"cflFactor": 1.0}'] [SHEET_GAP=2] [FRONT_DT=0.005] run_case.py LABEL DIM R METHOD T_END [CFL_MAX [CFL_MIN]]
EXTRA: more Configuration keys of the scene, as JSON.
SHEET_GAP: the wall sheet's distance from the first fluid row, in r (make_scenes.py; 2,
  the default and the timings' placement, starts the fluid compressed at the walls; 3 at rest).
FRONT_DT: also record the surge front every FRONT_DT s (a run for accuracy, not for timing):
  taichi_sph's definition, the largest x of fluid particles with >= 3 fluid neighbours
  within the support radius, measured from the inner face of the wall behind the column.
Per step (callback after each TimeStep::step()):
  rho = model density field (computed by the solver at the START of that step, i.e. of the
        state after the previous step; WCSPH stores max(rho, rho0), others the raw value)
  comp = max(rho/rho0 - 1, 0);  mean_comp = mean(comp), max_comp = max(comp)
  dt = t_after - t_before (the step size actually used), iters = TimeStep::getNumIterations()
"""
import json, math, os, sys, time
import numpy as np
import pysplishsplash as sph
sys.path.insert(0, "/tmp/peer")
from make_scenes import scene

label, dim, r, method, T = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
cfl_max = float(sys.argv[6]) if len(sys.argv) > 6 and sys.argv[6] != "-" else None
cfl_min = float(sys.argv[7]) if len(sys.argv) > 7 else (1e-6 if cfl_max is not None and cfl_max < 1e-4 else None)
extra = json.loads(os.environ.get("EXTRA", "{}"))
front_dt = float(os.environ.get("FRONT_DT", "0"))
os.makedirs("/tmp/peer/scenes", exist_ok=True); os.makedirs("/tmp/peer/results", exist_ok=True)
sfile = f"/tmp/peer/scenes/{label}.json"
scene(dim, r, method, sfile, cfl_max=cfl_max, cfl_min=cfl_min, extra_cfg=extra,
      sheet_gap=float(os.environ.get("SHEET_GAP", "2")))

base = sph.Exec.SimulatorBase()
base.init(useGui=False, sceneFile=sfile, useCache=False, outputDir=f"/tmp/peer/out/{label}", initialPause=False)
base.setValueFloat(base.STOP_AT, T)
base.initSimulation()
sim = sph.Simulation.getCurrent()
fm = sim.getFluidModel(0)
n = fm.numActiveParticles()
rho0 = fm.getDensity0()
ts = sim.getTimeStep()

def params(obj):
    out = {}
    if obj is None: return out
    for k in range(obj.numParameters()):
        nm, ty = obj.getName(k), obj.getType(k)
        try:
            if ty in (obj.FLOAT, obj.DOUBLE): v = obj.getValueFloat(k)
            elif ty == obj.BOOL: v = obj.getValueBool(k)
            elif ty in (obj.UINT32, obj.UINT16, obj.UINT8): v = obj.getValueUInt(k)
            elif ty in (obj.INT32, obj.INT16, obj.INT8, obj.ENUM): v = obj.getValueInt(k)
            elif ty == obj.STRING: v = obj.getValueString(k)
            else: v = f"type{ty}"
        except Exception as e:
            v = f"? {e}"
        out[nm] = v
    return out

settings = {
    "method": ts.getMethodName() if hasattr(ts, "getMethodName") else method,
    "n_fluid": n, "rho0": rho0, "particleRadius": sim.getParticleRadius(),
    "supportRadius": sim.getSupportRadius(), "sim2D": sim.is2DSimulation(),
    "simulation": params(sim), "timestep": params(ts),
    "viscosity": params(fm.getViscosityBase()), "xsph": params(fm.getXSPH()),
    "omp_threads": os.environ.get("OMP_NUM_THREADS"),
}
print(json.dumps(settings, default=str), flush=True)

rec = {"t": [], "dt": [], "mean": [], "max": [], "iters": [], "vmax": [], "front_t": [], "front_x": []}
state = {"t_prev": 0.0, "cb_time": 0.0, "diverged": None, "last_print": time.time(), "next_front": 0.0}
support2 = sim.getSupportRadius() ** 2


def front_position(X):
    """Largest x of a fluid particle with >= 3 fluid neighbours (r < support, self excluded)."""
    for i in np.argsort(-X[:, 0]):
        if (((X - X[i]) ** 2).sum(1) < support2).sum() - 1 >= 3:
            return float(X[i, 0])
    return float("nan")
tank = np.array([2.0, 1.2, 0.5])[:dim]

def cb():
    c0 = time.perf_counter()
    t = sph.TimeManager.getCurrent().getTime()
    rho = np.asarray(fm.getFieldBuffer("density"))[:n]
    comp = np.maximum(rho / rho0 - 1.0, 0.0)
    it = ts.getNumIterations()
    V = np.asarray(fm.getFieldBuffer("velocity")).reshape(-1, 3)[:n]
    vmax = float(np.sqrt((V.astype(np.float64) ** 2).sum(1).max()))
    rec["t"].append(t); rec["dt"].append(t - state["t_prev"]); state["t_prev"] = t
    rec["mean"].append(float(comp.mean())); rec["max"].append(float(comp.max()))
    rec["iters"].append(int(it)); rec["vmax"].append(vmax)
    if state["diverged"] is None:
        X = np.asarray(fm.getFieldBuffer("position")).reshape(-1, 3)[:n, :dim]
        if not np.all(np.isfinite(rho)) or not np.all(np.isfinite(X)):
            state["diverged"] = f"non-finite at t={t:.4f}"
        elif vmax > 50.0:
            state["diverged"] = f"vmax {vmax:.1f} m/s at t={t:.4f}"
        elif (X < -0.05).any() or (X > tank + 0.05).any():
            state["diverged"] = f"particles left tank at t={t:.4f}"
        if state["diverged"]:
            print("DIVERGED:", state["diverged"], flush=True)
            base.setValueFloat(base.STOP_AT, t * 0.999)  # stop loop at next check
    if front_dt and t >= state["next_front"] - 1e-9:
        X = np.asarray(fm.getFieldBuffer("position")).reshape(-1, 3)[:n, :dim].astype(np.float64)
        rec["front_t"].append(t); rec["front_x"].append(front_position(X))
        state["next_front"] += front_dt
    if time.time() - state["last_print"] > 30:
        state["last_print"] = time.time()
        print(f"  t={t:.4f} steps={len(rec['t'])} dt={rec['dt'][-1]:.2e} mean={comp.mean()*100:.3f}% max={comp.max()*100:.2f}% it={it} vmax={vmax:.2f}", flush=True)
    state["cb_time"] += time.perf_counter() - c0

base.setTimeStepCB(cb)
w0 = time.perf_counter()
base.runSimulation()
wall = time.perf_counter() - w0

a = {k: np.asarray(v) for k, v in rec.items()}
np.savez(f"/tmp/peer/results/{label}.npz", **a)
dt = a["dt"]; w = dt / dt.sum()
summary = {
    "label": label, "dim": dim, "r": r, "method": settings["method"], "n_fluid": n,
    "t_end": float(a["t"][-1]), "steps": int(len(dt)),
    "mean_comp_pct_stepavg": float(a["mean"].mean() * 100), "mean_comp_pct_timeavg": float((a["mean"] * w).sum() * 100),
    "max_comp_pct_stepavg": float(a["max"].mean() * 100), "max_comp_pct_timeavg": float((a["max"] * w).sum() * 100),
    "max_comp_pct_peak": float(a["max"].max() * 100), "mean_comp_pct_peak": float(a["mean"].max() * 100),
    "dt_mean": float(dt.mean()), "dt_min": float(dt.min()), "dt_max": float(dt.max()),
    "iters_mean": float(a["iters"].mean()), "iters_max": int(a["iters"].max()),
    "frac_steps_at_max_iters": float((a["iters"] >= 100).mean()),
    "vmax_peak": float(a["vmax"].max()),
    "wall_s_total": wall, "wall_s_callback": state["cb_time"], "wall_s_sim": wall - state["cb_time"],
    "diverged": state["diverged"], "cfl_max_override": cfl_max, "cfl_min_override": cfl_min,
    "settings": settings,
}
json.dump(summary, open(f"/tmp/peer/results/{label}.json", "w"), indent=1, default=str)
print("SUMMARY", json.dumps({k: v for k, v in summary.items() if k != "settings"}), flush=True)
os._exit(0)  # skip destructor timing dumps
