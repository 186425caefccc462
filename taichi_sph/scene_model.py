"""What a scene holds: frozen dataclasses in SI units, one per section of a scene file.

Every default lives once, here, with its unit; a scene file holds only what differs
from them (``scene.py`` reads and checks it). No Taichi import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

KERNELS = ("cubic_spline", "muller", "wendland_c2")
BOUNDARIES = ("particles", "planes")
EOS = ("tait", "linear")
SOLVERS = ("wcsph", "pcisph")
VISCOSITY_MODELS = ("laminar", "artificial")
FRAME_FORMATS = ("npz", "ply", "vtk")
PROBE_KINDS = ("pressure", "height")


UP_AXIS = 1  # y is up: tanks are width x height (x depth)


class SceneError(ValueError):
    """A scene file or override that cannot describe a simulation."""


@dataclass(frozen=True)
class Tank:
    size: tuple[float, ...] = (2.0, 1.2)  # m, inner extent; the inner faces are at 0 and size
    boundary: str = "particles"  # "particles" (Akinci 2012) | "planes" (report: clamp + bounce)
    layers: int = 2  # boundary particle layers behind each wall face
    volume: str = "lattice"  # boundary volume V_b: "lattice" = (2r)^dim | "akinci" = 1 / sum_k W_bk
    restitution: float = 0.0  # planes only: fraction of normal speed kept on a bounce


@dataclass(frozen=True)
class Block:
    min: tuple[float, ...] = (0.0, 0.0)  # m, lower corner of a box of fluid
    max: tuple[float, ...] = (0.5, 1.0)  # m, upper corner


@dataclass(frozen=True)
class Probe:
    """A point where a run records a value every ``output.probe_dt`` (``probes.py``):
    "pressure" in Pa (a pressure probe sits on a wall or obstacle face), or "height" in
    m, the free-surface height above the floor at the probe's horizontal position."""

    name: str = ""  # the probe's column in probes.csv
    kind: str = "pressure"  # "pressure" | "height"
    position: tuple[float, ...] = ()  # m, inside the tank or on its faces


PROBE_KEYS = ("name", "kind", "position")  # every [[probe]] table sets all three


@dataclass(frozen=True)
class Obstacle:
    """A solid box in the tank (``obstacles.py``): with particle walls, boundary particles
    like the walls', ``tank.layers`` rows deep inside each face off the tank's walls;
    with plane walls, a box the fluid is kept r away from, as from the walls."""

    min: tuple[float, ...] = ()  # m, lower corner, inside the tank
    max: tuple[float, ...] = ()  # m, upper corner; each extent >= tank.layers * 2r


OBSTACLE_KEYS = ("min", "max")  # every [[obstacle]] table sets both


@dataclass(frozen=True)
class Particles:
    radius: float = 0.005  # m; lattice spacing 2r, particle volume V0 = (2r)^dim
    support_factor: float = 4.0  # support radius = support_factor * radius


@dataclass(frozen=True)
class Physics:
    rest_density: float = 1000.0  # kg/m^3
    gravity: tuple[float, ...] | None = None  # m/s^2; None -> -9.81 along y (up is y in 2D and 3D)
    gravity_ramp: float = 0.0  # s; > 0 raises gravity smoothly from 0 over this time (Adami et al. 2012)
    viscosity_model: str = "laminar"  # "laminar" (Morris 1997) | "artificial" (Monaghan 1992)
    viscosity: float = 0.0  # laminar: kinematic viscosity nu in m^2/s; artificial: alpha (1)
    boundary_viscosity: float = 0.0  # same unit, fluid-wall friction; 0 = free slip
    # "cubic_spline" | "muller" (poly6 density, spiky gradient) | "wendland_c2" (for support 6r)
    kernel: str = "cubic_spline"
    # true: each fluid particle's pressure acceleration is multiplied by L_i, the inverse of
    # its kernel-gradient moment (Bonet & Lok 1999), which removes the moment's error from
    # the symmetric pressure gradient (docs/methods.md, Pressure gradient)
    gradient_correction: bool = False


@dataclass(frozen=True)
class Time:
    sim_time: float = 1.0  # s of simulated time
    cfl: float = 0.4  # multiplies every time-step bound
    dt: float = 0.0  # s; > 0 fixes the time step, 0 = adaptive
    dt_max: float = 0.001  # s, cap of the adaptive step (PCISPH's is also capped by pcisph.acoustic_cfl)
    frame_dt: float = 0.02  # s of simulated time between frames


@dataclass(frozen=True)
class WCSPH:
    eos: str = "tait"  # "tait" (Becker & Teschner 2007, eq. 7) | "linear" (report: k (rho - rho0))
    gamma: float = 7.0  # Tait exponent (1)
    speed_of_sound: float = 0.0  # m/s; 0 -> 10 * sqrt(2 g H), H = top of the fluid (~1 % compression)
    stiffness: float = 0.0  # m^2/s^2, k of the linear EOS p = k (rho - rho0); 0 -> c^2
    clamp_pressure: bool = True  # negative pressure set to 0 (free surface)
    # "summation": rho = sum_j m_j W_ij (the paper); "continuity": d rho / dt integrated,
    # with delta-SPH density diffusion (Molteni & Colagrossi 2009; Fourtakas et al. 2019)
    density: str = "summation"
    density_diffusion: float = 0.1  # delta of the diffusion term (1); 0 = none
    # fraction of the support added to the neighbour-list radius (Verlet lists): lists are
    # rebuilt once a particle has moved half of it, not every step; 0 = every step
    neighbor_skin: float = 0.2


@dataclass(frozen=True)
class PCISPH:
    tolerance: float = 1.0  # %, density error allowed at the end of the loop (the paper's eta)
    error_measure: str = "max"  # "max" | "mean" over fluid particles of max(rho*/rho0 - 1, 0)
    min_iterations: int = 3
    max_iterations: int = 50
    # a step still above the tolerance after max_iterations is redone with half its dt
    # (half delta where its loop diverged), up to this many times (adaptive dt,
    # min_iterations < max_iterations); 0 = never
    step_retries: int = 3
    # a step whose prediction moves a fluid particle farther than this many smoothing
    # lengths h (half the support: the spacing 2r at support 4r) is redone the same way:
    # its pressure gradients and neighbour lists are those of x(t); 0 = never (as above)
    max_shift: float = 1.0
    clamp_pressure: bool = True  # negative pressure set to 0 (free surface)
    # fraction of the last step's pressure a step starts from (not in the paper, which
    # starts from 0): 0.5 is IISPH's initial guess (Ihmsen et al. 2014); see docs/methods.md
    warm_start: float = 0.0
    # true: the loop ends on the error of the positions the step advances to; false: as
    # Algorithm 1, one more pressure force after the last measured error (unchecked; it
    # once blew up the 2D dam break at the corner impact, t = 0.53 s; see docs/methods.md)
    final_check: bool = True
    # PCISPH's step is also capped at acoustic_cfl h / c0, c0 the scene's reference speed
    # of sound (``wcsph.speed_of_sound``: 10 sqrt(2 g H) by default), so the cap shrinks
    # with the particle size. The loop restarts from p = 0 each step and stops at the
    # tolerance, which leaves the pressure short once dt / h grows: still water within
    # 2 % up to 2.2, -4.5 % at 2.35, -12 % at 3.1 (see docs/methods.md). 0 = off (dt_max only)
    acoustic_cfl: float = 2.0


@dataclass(frozen=True)
class Output:
    format: str = "npz"  # frame files: "npz" | "ply" | "vtk" (.vtp frames, frames.pvd, walls.vtp)
    probe_dt: float = 1e-3  # s of simulated time between rows of probes.csv
    # a pressure probe's reading: "carried", each particle's pressure carried to the point
    # with its hydrostatic part (as the walls' is), or "shepard", the plain kernel average
    probe_pressure: str = "carried"


@dataclass(frozen=True)
class Scene:
    name: str = "unnamed"
    description: str = ""
    dim: int = 2
    solver: str = "wcsph"  # "wcsph" | "pcisph"
    tank: Tank = field(default_factory=Tank)
    blocks: tuple[Block, ...] = (Block(),)
    particles: Particles = field(default_factory=Particles)
    physics: Physics = field(default_factory=Physics)
    time: Time = field(default_factory=Time)
    wcsph: WCSPH = field(default_factory=WCSPH)
    pcisph: PCISPH = field(default_factory=PCISPH)
    output: Output = field(default_factory=Output)
    probes: tuple[Probe, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()

    @property
    def gravity(self) -> tuple[float, ...]:
        if self.physics.gravity is not None:
            return self.physics.gravity
        return tuple(-9.81 if d == UP_AXIS else 0.0 for d in range(self.dim))

    @property
    def fluid_height(self) -> float:
        """m, top of the highest fluid block above the tank floor."""
        return max(b.max[UP_AXIS] for b in self.blocks)

    @property
    def speed_of_sound(self) -> float:
        """m/s. Becker & Teschner 2007, sec. 3: c >= v_max / sqrt(eta), eta = 1 %."""
        if self.wcsph.speed_of_sound > 0:
            return self.wcsph.speed_of_sound
        g = math.sqrt(sum(c * c for c in self.gravity))
        return 10.0 * math.sqrt(2.0 * g * max(self.fluid_height, self.particles.radius))


SECTIONS = {
    "tank": Tank,
    "particles": Particles,
    "physics": Physics,
    "time": Time,
    "wcsph": WCSPH,
    "pcisph": PCISPH,
    "output": Output,
}
