"""A team: the CPU's worker threads running one kernel's passes together.

Each top-level parallel loop of a CPU kernel wakes Taichi's thread pool: 40-60 us on the
2-core test machine with the workers pinned (``threads``), 100-200 us unpinned, which is
why scenes under ``grid.SERIAL_PASSES_MAX`` particles run every pass on one thread where
no team is formed.
A team kernel is one parallel loop (``run``), ``for q in range(team.loop_items)``, whose
items ``team.member(q) >= 0`` are its members (see MEMBER_ITEMS). Both solvers' CPU steps
are team kernels: the same loop with each solver's body. Each member takes its share
of every pass, and the members meet at spin barriers between passes, so the pool is
woken once a kernel instead of once a pass (a barrier costs 1-2 us). What must run on
one thread (the counting sort, whose ranks would otherwise depend on timing) runs on
member 0 while the others wait.

Member 0 waits ``JOIN_SPINS`` rounds for the others. If one has not come (its core busy
elsewhere), member 0 runs every share itself and the late member leaves at once. The
shares are the same either way, and every sum over particles is taken per share and
added in share order, so a solo run gives the team's run bit for bit. Where the team
has not formed in ``MISSES_BEFORE_ALONE`` launches in a row, the next launches run
*alone*: the same shares on the launching thread, in a variant of the kernel that does
not wake the pool (``JoinPolicy``); the team is tried again after each pause.

Taichi's CFG optimisation (store-to-load forwarding and dead stores over the whole
kernel) took most of the compile time of a kernel this size: the 2D PCISPH team step
compiled in 11.5 s with it and 2.8-3.1 s without, and ran as fast (2.24 / 2.30 ms per
step). It is also the pass that reasons as if one thread ran the kernel, so team kernels
are compiled without it (``compiled_plainly``).
"""

import contextlib

import taichi as ti

from .odop import data_oriented

JOIN_SPINS = 20_000  # rounds member 0 waits for the rest (about 0.5 ms; they come in 25-110 us)
# Items of the team loop per member, of which only the first works. Taichi's pool runs a
# loop of a few hundred items on one thread, one item after the other (2 x 256 did, 2 x 1024
# did not, measured), which would leave member 0 waiting for a member that comes only
# after it.
MEMBER_ITEMS = 4096
SUMS = 16  # partial sums per share: each reduction of a step has its own slots, so a
# member that runs ahead into the next reduction never overwrites a sum still being read
DENSITY_ERROR_SUMS = 0  # PCISPH's loop: sum and max of the compression
SHIFT_SUMS = 2  # PCISPH: the largest |x* - x|^2
INTEGRATE_SUMS = 3  # the integration's 7
FORMED_SLOT = 12  # out[FORMED_SLOT]: 1 where the last joined launch's team formed, 0 where member 0 ran solo
# After this many launches in a row that the others did not join in time, member 0 runs
# the next launches alone on the launching thread, twice as many after each miss of a
# retry, at most ALONE_MAX in a row (see JoinPolicy)
MISSES_BEFORE_ALONE = 8
ALONE_MAX = 1024
MAX_SIZE = 4  # members at most: more cores than this do not pay at the sizes teams run


@contextlib.contextmanager
def compiled_plainly(alone: bool = False):
    """Kernels first called inside compile without Taichi's CFG optimisation (see the
    module docstring); kernels compiled before are not affected. ``alone`` (a team
    kernel's one-thread variant): nor with loop-invariant loads of fields kept in
    registers. In that serial task the passes' loops run inside the team's, and the
    partial sums a pass stores in ``Team.sums`` were read back from before the stores
    (the largest shift of the step before: the redos of a 2D PCISPH run came a step late)."""
    cfg = ti.lang.impl.current_cfg()
    keep = cfg.cfg_optimization, cfg.cache_loop_invariant_global_vars
    cfg.cfg_optimization = False
    cfg.cache_loop_invariant_global_vars = keep[1] and not alone
    try:
        yield
    finally:
        cfg.cfg_optimization, cfg.cache_loop_invariant_global_vars = keep


class JoinPolicy:
    """When team launches run alone. Member 0 waits up to 0.5 ms for the others: on a
    machine whose idle cores wake slowly (a 2-core microVM: often later than that)
    nearly every step paid the wait, and even a solo run, which does not wait, was
    slower than the one-thread kernels (its launch still wakes the pool). After
    MISSES_BEFORE_ALONE launches in a row whose team did not form, the next launches run
    alone (member 0 runs what a solo run runs, so the run is the same bit for bit), then
    the team is tried once more; each missed try doubles the pause, up to ALONE_MAX, and
    a formed team ends it. One policy serves every team of the process (``JOINS``): how
    fast the cores wake is the machine's, and a new simulation then compiles only the
    variant it runs."""

    def __init__(self):
        self.misses = 0  # launches in a row whose team did not form
        self.alone_left = 0  # launches to run alone before the team is tried again
        self.alone_next = MISSES_BEFORE_ALONE  # how many, after the next misses

    def next_alone(self) -> bool:
        if self.alone_left > 0:
            self.alone_left -= 1
            return True
        return False

    def joined_or_not(self, formed: bool) -> None:
        if formed:
            self.misses, self.alone_next = 0, MISSES_BEFORE_ALONE
            return
        self.misses += 1
        if self.misses >= MISSES_BEFORE_ALONE:
            self.alone_left = self.alone_next
            self.alone_next = min(2 * self.alone_next, ALONE_MAX)
            self.misses = MISSES_BEFORE_ALONE - 1  # the retry's miss starts a longer pause


JOINS = JoinPolicy()


def make_team(grid):
    """A team of the pinned CPU workers (``threads``), at most MAX_SIZE, for a grid on the
    CPU; None where fewer than two are pinned (or on a GPU)."""
    from .threads import pinned_workers

    size = min(pinned_workers(), MAX_SIZE)
    return Team(size) if grid.on_cpu and size >= 2 else None


@ti.func
def share(part, parts, n):
    """The part-th of ``parts`` near-equal pieces of range(n): (first, end)."""
    return part * n // parts, (part + 1) * n // parts


@ti.func
def _read(field: ti.template()):
    return ti.atomic_add(field[None], 0)  # an atomic read: the spin sees the others' writes


@data_oriented
class Team:
    in_checkpoints = False  # how a step runs, not what it reads: a run may resume on any machine

    def __init__(self, size: int):
        assert size >= 2
        self.size = size
        self.run_solo = False  # member 0 runs every launch alone (the same run: tests)
        self.joined = ti.field(ti.i32, ())  # members other than 0 checked in to this launch
        self.verdict = ti.field(ti.i32, ())  # 2 launch + 1: the team works; + 2: member 0 alone
        self.arrived = ti.field(ti.i32, ())  # members at the current barrier
        self.generation = ti.field(ti.i32, ())  # barriers passed
        self.sums = ti.field(float, (size, SUMS))  # per share: the partial sums of the last reduction
        self.launches = 0  # team kernels launched (the join protocol counts them)
        self.formed = ti.field(ti.i32, ())  # of them run by the whole team, not by member 0 alone
        self.policy = JOINS  # when launches run alone (the process's: the cores are the machine's)
        self.alone_launches = 0  # launches run alone so far

    @property
    def loop_items(self) -> int:
        return self.size * MEMBER_ITEMS

    @ti.func
    def member(self, q):
        """The member that item q of the team loop is, or -1."""
        return ti.select(q % MEMBER_ITEMS == 0, q // MEMBER_ITEMS, -1)

    def next_alone(self) -> bool:
        """Whether the next launch runs on the launching thread alone (``JoinPolicy``);
        never for a forced solo run (``run_solo``)."""
        if not self.run_solo and self.policy.next_alone():
            self.alone_launches += 1
            return True
        return False

    def joined_or_not(self, formed: bool) -> None:
        """Record whether the team of the last launch (not run alone) formed; a forced
        solo run (``run_solo``) says nothing of the machine."""
        if not self.run_solo:
            self.policy.joined_or_not(formed)

    def next_launch(self) -> int:
        """The id a team kernel takes as its ``launch`` argument."""
        self.launches += 1
        return self.launches - 1

    @ti.func
    def run(self, launch, solo, body: ti.template(), args: ti.template(), out: ti.template(), alone: ti.template()):
        """A team kernel's one parallel loop (its only statement): each member joins the
        launch (``join``), then runs ``body(member, complete, p0, p1, args, out)`` on its
        shares; ``args`` is a tuple of the kernel's scalar arguments (read by index: an
        unpacked tuple would copy a static one into a variable), ``out`` its ndarray.
        ``alone``: member 0 runs every share on the launching thread, as in a solo run,
        without waking the thread pool (see ``Team.next_alone``)."""
        if ti.static(alone):
            ti.loop_config(serialize=True)
            for _ in range(1):
                body(0, False, 0, self.size, args, out)
        else:
            for q in range(self.loop_items):
                member = self.member(q)
                if member >= 0:
                    works, complete = self.join(member, launch, solo)
                    if works:
                        p0, p1 = self.parts(member, complete)
                        body(member, complete, p0, p1, args, out)
                    if member == 0:
                        out[FORMED_SLOT] = ti.select(complete, 1.0, 0.0)

    @ti.func
    def join(self, member, launch, force_solo):
        """(whether this member works, whether the whole team works). Member 0 waits
        for the others to check in, then posts the verdict for this launch: team, or
        solo where one has not come within ``JOIN_SPINS`` (or ``force_solo``). The others
        wait for the verdict; turned away, a member takes its check-in back, so
        ``joined`` is 0 again when the launch ends."""
        works, complete = True, True
        team_verdict = 2 * launch + 1
        if member == 0:
            spins = 0
            while _read(self.joined) < self.size - 1 and spins < JOIN_SPINS and not force_solo:
                spins += 1
            complete = _read(self.joined) == self.size - 1 and not force_solo
            if complete:
                ti.atomic_sub(self.joined[None], self.size - 1)  # all are in: none checks in again
                ti.atomic_max(self.verdict[None], team_verdict)
                self.formed[None] += 1
            else:
                ti.atomic_max(self.verdict[None], team_verdict + 1)
        else:
            ti.atomic_add(self.joined[None], 1)
            while _read(self.verdict) < team_verdict:
                pass
            complete = _read(self.verdict) == team_verdict
            works = complete
            if not complete:
                ti.atomic_sub(self.joined[None], 1)
        return works, complete

    @ti.func
    def each_share(self, complete, p0, p1, n, span: ti.template()):
        """``span(lo, hi)`` over this member's shares of range(n), then a barrier."""
        for part in range(p0, p1):
            lo, hi = share(part, self.size, n)
            span(lo, hi)
        self.barrier(complete)

    @ti.func
    def barrier(self, complete):
        """Wait until every member has arrived (a no-op for a solo run)."""
        if complete:
            gen = _read(self.generation)
            if ti.atomic_add(self.arrived[None], 1) == self.size - 1:
                ti.atomic_sub(self.arrived[None], self.size)
                ti.atomic_add(self.generation[None], 1)
            else:
                while _read(self.generation) == gen:
                    pass

    @ti.func
    def parts(self, member, complete):
        """The shares this member takes: its own, or all of them in a solo run."""
        p0, p1 = member, member + 1
        if not complete:
            p0, p1 = 0, self.size
        return p0, p1

    @ti.func
    def total(self, k):
        """sum over shares of sums[:, k], in share order."""
        acc = 0.0
        for part in range(self.size):
            acc += self.sums[part, k]
        return acc

    @ti.func
    def largest(self, k):
        acc = self.sums[0, k]
        for part in range(1, self.size):
            acc = ti.max(acc, self.sums[part, k])
        return acc
