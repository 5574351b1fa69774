"""What follows the iterations: particle sleeping (in the last iteration's move) and
the restitution velocity pass (after it), both off by default.

- sleep_speed (cm/s): after the last iteration, a particle with a contact that moved
  less than sleep_speed * dt this step is put back where the step began, at rest and
  without spin (Macklin et al. 2014, "particle sleeping"): the residual motion of an
  unconverged solve no longer keeps a settled bed creeping; a grain that flows moves
  faster and is not touched. It takes momentum out where it acts.
- restitution e: after the last iteration a velocity pass (Mueller et al. 2020, sec.
  3.5) sets the relative normal velocity of each pair the solve left touching (closer
  than TOUCH (ri + rj)) to -e times its value before the stage, when the pair was
  approaching: dv = (target - vn) (1 - w) n (laws.rebound), averaged over those pairs.
  A literal 0 compiles no pass (Niagara's: the contact is resolved in position only;
  an edit to a value recompiles).
"""

from ..api import Block, ti
from . import laws, neighbours, snapshot

TOUCH = 1.001  # restitution acts on pairs closer than 1.001 (ri + rj) after the solve


def sleep(s):
    """ti.func(xi, previ, i) -> (xi, asleep): particle i's new position, put back at
    previ where it sleeps (the last iteration, slower than sleep_speed)."""
    sleeps, iteration, last, sleep_speed, dt = s.sleeps, s.iteration, s.last, s.sleep_speed, s.dt

    @ti.func
    def sleep(xi, previ, i):
        asleep = False
        if ti.static(sleeps):  # particle sleeping, after the last iteration
            asleep = iteration[None] == last and \
                (xi - previ).norm() < sleep_speed(i) * dt(i)
            if asleep:
                xi = previ  # at rest where the step began, without spin
        return xi, asleep
    return sleep


def restitution(s):
    """(gather_velocity, rebound): ti.funcs(k) over the snapshot's places after the last
    iteration: the positions and velocities the iterations left, then each particle's
    rebound from the pairs left touching."""
    g, base, P, V, sx, sv, svpre, sr, sm, su, se = s.g, s.base, s.P, s.V, s.sx, s.sv, s.svpre, \
        s.sr, s.sm, s.su, s.se
    iteration, last, any_restitution, ecombine, upct, simulate = s.iteration, s.last, \
        s.any_restitution, s.ecombine, s.upct, s.simulate
    weight, rebound_dv = snapshot.weight(s), laws.rebound

    @ti.func
    def gather_velocity(k):
        if iteration[None] == last and any_restitution[None] != 0:
            j = g.own(k)
            if j >= 0:
                sx[k], sv[k] = P[j], V[j]  # where the iterations left them

    @ti.func
    def rebounding(k, q, dv, c):
        """Neighbour q's share of the restitution of the particle at place k, if the
        iterations left them touching (within TOUCH of contact)."""
        delta = sx[k] - sx[q]
        d = delta.norm()
        if d > 1e-5 and d < (sr[k] + sr[q]) * TOUCH:
            n = delta / d
            before = (svpre[k] - svpre[q]).dot(n)
            if before < 0.0:  # they were approaching
                e = ecombine(se[k], se[q])
                vn = (sv[k] - sv[q]).dot(n)
                w = weight(sm[k], sm[q], su[k] != 0, q, upct(g.own(k)))
                dv += rebound_dv(e, before, vn, w, n)
            c += 1
        return dv, c

    rebound_around = neighbours.around(s, rebounding)

    @ti.func
    def rebound(k):
        i = g.own(k)
        if iteration[None] == last and any_restitution[None] != 0 and i >= 0:
            if simulate(i) and su[k] == 0:
                dv, count = rebound_around(k, g.unlinear(g.cell[base + i]),
                                           ti.Vector([0.0, 0.0, 0.0]), 0)
                if count > 0:
                    V[i] = sv[k] + dv / count
    return gather_velocity, rebound


def post(s) -> list:
    """The blocks after the iterations: restitution (where compiled in), the mean overlap."""
    rebounds = []
    if s.rebounds:
        gather_velocity, rebound = restitution(s)
        rebounds = [Block(gather_velocity, s.every), Block(rebound, s.every)]
    return rebounds + [Block(snapshot.average(s), 1)]
