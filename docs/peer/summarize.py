import json, glob, os
order = ["wc2d5k", "pci2d5k", "df2d5k", "df2d5k_default", "wc2d20k", "pci2d20k", "wc3d21k", "pci3d21k", "df3d21k"]
rows = []
for lab in order + sorted(set(os.path.basename(p)[:-5] for p in glob.glob("/tmp/peer/results/*.json")) - set(order) - {"test_pci2d"}):
    p = f"/tmp/peer/results/{lab}.json"
    if not os.path.exists(p): continue
    s = json.load(open(p))
    st = s["settings"]["simulation"]
    case = f"{s['dim']}D r={s['r']:g} ({s['n_fluid']:,})"
    it = f"{s['iters_mean']:.2f} (max {s['iters_max']})" if s["method"] != "WCSPH" else "-"
    rows.append(f"| {lab} | {case} | {s['method']} | {st['cflMaxTimeStepSize']:.3g} | {s['t_end']:.3f} | {s['mean_comp_pct_stepavg']:.3f} | {s['max_comp_pct_stepavg']:.2f} | "
                f"{s['mean_comp_pct_timeavg']:.3f} | {s['max_comp_pct_timeavg']:.2f} | {s['max_comp_pct_peak']:.1f} | {s['dt_mean']:.3g} ({s['dt_min']:.2g}-{s['dt_max']:.2g}) | {it} | {s['steps']} | "
                f"{s['wall_s_sim']:.1f} | {s['diverged'] or 'no'} |")
hdr = ("| run | case (fluid particles) | solver | cflMax s | t_end s | mean comp % (step-avg) | per-step max comp % (step-avg) | "
       "mean comp % (dt-weighted) | per-step max % (dt-weighted) | peak max % | dt mean s (min-max) | iterations mean (max) | steps | wall s (1 thread, niced) | diverged |\n"
       "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
table = hdr + "\n" + "\n".join(rows)
print(table)
open("/tmp/peer/table.md", "w").write(table + "\n")

# second table: same metrics restricted to the first 0.5 s (from the per-step npz)
import numpy as np
rows2 = []
for lab in order:
    p = f"/tmp/peer/results/{lab}.npz"
    if not os.path.exists(p): continue
    a = np.load(p); m = a["t"] <= 0.5 + 1e-9
    it = a["iters"][m]
    rows2.append(f"| {lab} | {m.sum()} | {a['mean'][m].mean()*100:.3f} | {a['max'][m].mean()*100:.2f} | {a['dt'][m].mean():.3g} | {it.mean():.2f} |")
t2 = ("| run | steps to 0.5 s | mean comp % (step-avg, 0-0.5 s) | per-step max % (step-avg, 0-0.5 s) | dt mean s | iterations mean |\n|---|---|---|---|---|---|\n" + "\n".join(rows2))
print(t2)
open("/tmp/peer/table05.md", "w").write(t2 + "\n")
