"""
The per-sample law of the synthesized (mixsyn) controller: a state-space difference equation.

``tustin`` discretises the design's continuous controller at the loop rate; ``MixsynLaw`` runs
x+ = A x + B e, u = C x + D e in plain scalar Python (no numpy per sample), with anti-windup
by conditional integration of the integrator mode under the torque limit and bumpless entry
from the other laws.  ``control_law.JointController`` imports it only when mixsyn is selected.
"""

import math

from dualjoint_ros.core.control_law import clamp, ControllerConfigError, DT_REL_TOLERANCE

__all__ = ['MixsynLaw', 'tustin']


def _solve(matrix, vectors):
    """Return matrix^-1 applied to each column in vectors (Gauss-Jordan, partial pivoting)."""
    n = len(matrix)
    rows = [list(matrix[i]) + [v[i] for v in vectors] for i in range(n)]
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(rows[r][col]))
        if rows[pivot][col] == 0.0:
            raise ControllerConfigError('mixsyn: singular matrix in the discretisation')
        rows[col], rows[pivot] = rows[pivot], rows[col]
        scale = rows[col][col]
        rows[col] = [x / scale for x in rows[col]]
        for r in range(n):
            if r != col and rows[r][col] != 0.0:
                factor = rows[r][col]
                rows[r] = [x - factor * y for x, y in zip(rows[r], rows[col], strict=True)]
    return [[rows[i][n + k] for i in range(n)] for k in range(len(vectors))]


def tustin(a, b, c, d, dt):
    """
    Return (Ad, Bd, Cd, Dd) of the bilinear (Tustin) discretisation of (A, B, C, D) at dt.

    With M = I - (dt/2) A: Ad = M^-1 (I + (dt/2) A), Bd = M^-1 B dt, Cd = C M^-1,
    Dd = D + (dt/2) C M^-1 B (scipy's cont2discrete 'bilinear' realization).  Plain Python,
    so a sample with an unusual dt can be served without numpy.
    """
    n = len(b)
    h = 0.5 * dt
    m = [[(1.0 if i == j else 0.0) - h * a[i][j] for j in range(n)] for i in range(n)]
    p = [[(1.0 if i == j else 0.0) + h * a[i][j] for i in range(n)] for j in range(n)]
    columns = _solve(m, p + [list(b)])  # M^-1 (I + hA) by columns, then M^-1 B
    ad = tuple(tuple(columns[j][i] for j in range(n)) for i in range(n))
    m_inv_b = columns[n]
    m_transposed = [[m[j][i] for j in range(n)] for i in range(n)]
    cd = tuple(_solve(m_transposed, [list(c)])[0])  # C M^-1 = (M^-T C^T)^T
    bd = tuple(x * dt for x in m_inv_b)
    dd = d + h * sum(ci * bi for ci, bi in zip(c, m_inv_b, strict=True))
    return ad, bd, cd, dd


class MixsynLaw:
    """
    The mixsyn controller: x_k+1 = Ad x_k + Bd e_k, u_k = Cd x_k + Dd e_k, with anti-windup.

    Built from a ``synthesis.MixsynDesign``: a continuous controller in real modal form whose
    mode ``integrator_index`` is an integrator decoupled from the others.  Tustin at the
    design's sample period (coefficients computed once); a sample whose dt differs by more
    than 1 % uses coefficients recomputed in plain Python for that dt (one cached entry).

    Anti-windup: conditional integration of the integrator mode, the rule the PID uses: while
    the torque is saturated, the integrator is frozen on a sample where its change would push
    the torque further into the limit; the stable modes run on (a bounded error keeps them
    bounded: they cannot wind up).  The integrator's torque Cd_i x_i is kept within
    +/- torque_limit, and the integrator is frozen while the applied torque is not followed
    (``hold_integral``), as the PID integral.  The states then stay those of the linear law
    for the errors actually seen, except the integrator, which holds what the limit allowed.
    Measured on the exact double integrator, 0.3 rad step (linear: 23 % overshoot, 2 % band
    reached at 1.01 s): at 10 N m this rule gives 19 % and 1.24 s, the integrator clamp alone
    29 % and 1.24 s.  Two state-feedback forms were tried and rejected: the Hanus conditioned
    ('observer') form, states driven by the realisable error e + (u_sat - u) / Dd, gave 58 %
    (its saturated dynamics are K's zeros, -2.6 +/- 2.4j rad/s, slower than the loop);
    back-calculation into the integrator, x_i += (u_sat - u) / Cd_i, writes the excess of K's
    large feedthrough (Dd about 800 N m/rad) into the slow integrator and drove a 0.1 rad step
    at 40 N m to -1.6 rad on an earlier design.
    """

    __slots__ = ('design', 'state', '_design_dt', '_design_coefficients', '_cached_dt',
                 '_cached_coefficients', '_index')

    def __init__(self, design, sample_period):
        """Discretise the design at sample_period; start with a zero state."""
        self.design = design
        self._index = design.integrator_index
        self._design_dt = sample_period
        self._design_coefficients = tustin(design.a, design.b, design.c, design.d,
                                           sample_period)
        self._cached_dt = None
        self._cached_coefficients = None
        if self._design_coefficients[2][self._index] == 0.0 or self._design_coefficients[3] == 0.0:
            raise ControllerConfigError(
                'mixsyn: the integrator is not observable in u, or K has no feedthrough')
        self.reset()

    def reset(self):
        """Zero the controller state."""
        self.state = [0.0] * len(self.design.b)

    @property
    def integral(self):
        """Return the integrator mode's torque Cd_i x_i (N m) at the design period."""
        return self._design_coefficients[2][self._index] * self.state[self._index]

    def coefficients(self, dt):
        """Return (Ad, Bd, Cd, Dd) for this dt (design, or recomputed and cached)."""
        if abs(dt - self._design_dt) <= DT_REL_TOLERANCE * self._design_dt:
            return self._design_coefficients
        cached = self._cached_dt
        if cached is None or abs(dt - cached) > DT_REL_TOLERANCE * cached:
            d = self.design
            self._cached_coefficients = tustin(d.a, d.b, d.c, d.d, dt)
            self._cached_dt = dt
        return self._cached_coefficients

    def output(self, error, dt):
        """Return u = Cd x + Dd e (N m) for the current state."""
        _, _, cd, dd = self.coefficients(dt)
        return sum(ci * xi for ci, xi in zip(cd, self.state, strict=True)) + dd * error

    def next_state(self, error, excess, dt, limit, hold_integral):
        """
        Return the next state (a new list); excess = u_sat - u of this sample (0 unsaturated).

        The state is not changed here: the caller commits it once every value is finite.
        """
        ad, bd, cd, _ = self.coefficients(dt)
        x = self.state
        new = [sum(aij * xj for aij, xj in zip(row, x, strict=True)) + bi * error
               for row, bi in zip(ad, bd, strict=True)]
        i = self._index
        c_i = cd[i]
        deepens = excess != 0.0 and (new[i] - x[i]) * c_i * excess < 0.0
        if hold_integral or deepens:
            new[i] = x[i]
        else:
            new[i] = clamp(new[i] * c_i, limit) / c_i
        return new

    def initialise(self, error, torque, dt, limit):
        """
        Set the state for a bumpless start: steady stable modes, u = torque for this error.

        The stable modes take their steady state for the error held constant, x = (I - Ad)^-1
        Bd e; the integrator then makes Cd x + Dd e equal torque (its share within +/- limit).
        """
        ad, bd, cd, dd = self.coefficients(dt)
        i = self._index
        others = [j for j in range(len(bd)) if j != i]
        state = [0.0] * len(bd)
        if others:
            matrix = [[(1.0 if r == c else 0.0) - ad[r][c] for c in others] for r in others]
            steady = _solve(matrix, [[bd[r] * error for r in others]])[0]
            for j, value in zip(others, steady, strict=True):
                state[j] = value
        rest = sum(cd[j] * state[j] for j in others) + dd * error
        state[i] = clamp(torque - rest, limit) / cd[i]
        if all(math.isfinite(x) for x in state):
            self.state = state
