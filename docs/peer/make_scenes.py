"""Write a SPlisHSPlasH 2.19 dam-break scene matching taichi_sph's dam_break(_2d) geometry.

Fluid particles sit on the lattice r + k*2r inside the column [0,0.5]x[0,1.0](x[0,0.5]),
k < floor(L/2r) (same count as taichi_sph: 5,000 / 20,000 / 21,780), where taichi_sph puts
them.  SPlisHSPlasH's Akinci walls are a single sampled sheet on the tank mesh, grown by
(sheet_gap - 1) r on every side, so that the sheet lies ``sheet_gap`` r from the fluid rows
at x = r, y = r (and z = r in 3D); the 3D column's last z row (0.473 m at r = 11 mm) is
farther from its sheet, as it is from taichi_sph's wall.

sheet_gap = 2 (the default) is SPlisHSPlasH's own convention (a FluidBlock starting at a
wall face leaves a 2r gap), used for every timing; the fluid then starts 12-14 % compressed at
the walls, and its WCSPH and 3D DFSPH burst at t = 0.  sheet_gap = 3 (env SHEET_GAP=3) starts
it at rest (0-0.09 %), as taichi_sph starts, but its PCISPH at 2D 20k then diverges at
t = 0.038 s.
"""
import json, math, sys

BOX = "/tmp/peer/venv/bin/data/models/UnitBox.obj"   # unit cube [-0.5,0.5]^3 shipped with the wheel

def scene(dim, r, method, out, cfl_max=None, cfl_min=None, extra_cfg=None, sheet_gap=2.0):
    d = 2 * r
    grow = (sheet_gap - 1.0) * r  # the mesh's faces beyond the tank's, on every side
    cfg = {
        "particleRadius": r,
        "simulationMethod": method,
        "gravitation": [0, -9.81, 0],
        "cflMethod": 1,
        "boundaryHandlingMethod": 0,
        "WCSPH": {"stiffness": 2.8e5, "exponent": 7},
    }
    if dim == 2:
        cfg["sim2D"] = True
    if cfl_max is not None:
        cfg["cflMaxTimeStepSize"] = cfl_max
        cfg["timeStepSize"] = cfl_max
    if cfl_min is not None:
        cfg["cflMinTimeStepSize"] = cfl_min
    if extra_cfg:
        cfg.update(extra_cfg)
    tank = [2.0, 1.2, 0.5] if dim == 3 else [2.0, 1.2]
    col = [0.5, 1.0, 0.5] if dim == 3 else [0.5, 1.0]
    n = [math.floor(L / d + 1e-6) for L in col]
    # denseMode 0 puts particles at start + 2r*(i+1), i < round((end-start)/2r) - 1
    start = [-r] * dim
    end = [-r + (k + 1) * d for k in n]
    if dim == 2:
        scale = [tank[0] + 2 * grow, tank[1] + 2 * grow, 1.0]
        trans = [tank[0] / 2, tank[1] / 2, 0.0]
        start.append(-0.5); end.append(0.5)
    else:
        scale = [t + 2 * grow for t in tank]
        trans = [t / 2 for t in tank]
    sc = {
        "Configuration": cfg,
        "Materials": [{"id": "Fluid", "density0": 1000, "viscosityMethod": 1,
                       "Standard viscosity": {"viscosity": 0.001, "viscosityBoundary": 0.0}}],
        "RigidBodies": [{"geometryFile": BOX, "translation": trans,
                         "rotationAxis": [1, 0, 0], "rotationAngle": 0, "scale": scale,
                         "isDynamic": False, "isWall": True, "mapInvert": True,
                         "mapThickness": 0.0, "mapResolution": [40, 30, 10], "samplingMode": 1}],
        "FluidBlocks": [{"denseMode": 0, "start": start, "end": end,
                         "translation": [0, 0, 0], "scale": [1, 1, 1]}],
    }
    json.dump(sc, open(out, "w"), indent=1)
    return sc

if __name__ == "__main__":
    dim, r, method, out = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    scene(dim, r, method, out)
