"""
Joint geometry and kinematics of the dual-actuator joint (eqs. 1, 2, 5-7).

The joint is parameterised by the separating angle ``psi``, the crank arm ``r`` and the
shortest actuator length ``k`` (paper, section 3); ``lambda = r + k``.  Default values are
project estimates (physics.md): the paper does not publish its geometry.
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import finite_number

__all__ = ['Geometry', 'GeometryError']


class GeometryError(ConfigurationError):
    """A geometry parameter violates its physical constraint."""


@dataclass(frozen=True)
class Geometry:
    """
    Validated joint geometry: psi (rad), r (m), k (m).

    Defaults **[estimate]**: r = 0.05 m, k = 0.20 m, psi = 90 deg (physics.md).
    """

    psi: float = math.pi / 2.0
    r: float = 0.05
    k: float = 0.20

    def __post_init__(self):
        """Reject non-finite values, non-positive lengths and psi outside (0, pi)."""
        for name in ('psi', 'r', 'k'):
            finite_number(f'geometry.{name}', getattr(self, name), GeometryError)
        if self.r <= 0.0:
            raise GeometryError(f'geometry.r must be > 0 m, got {self.r!r}')
        if self.k <= 0.0:
            raise GeometryError(f'geometry.k must be > 0 m, got {self.k!r}')
        if not 0.0 < self.psi < math.pi:
            raise GeometryError(f'geometry.psi must lie in (0, pi) rad, got {self.psi!r}')

    @property
    def lam(self):
        """Return lambda = r + k (m), the distance from the joint axis to the actuator base."""
        return self.r + self.k

    @property
    def length_limits(self):
        """Return (k, k + 2 r): the bounds of both actuator lengths (m)."""
        return self.k, self.k + 2.0 * self.r

    @property
    def load_sharing_range(self):
        """Return (0, psi): the open range of gamma where both moment arms are non-zero."""
        return 0.0, self.psi

    def lengths(self, gamma):
        """Return (rho_1, rho_2) in m for joint angle gamma in rad (eqs. 1-2)."""
        lam, r = self.lam, self.r
        base = lam * lam + r * r
        two_lr = 2.0 * lam * r
        rho_1 = math.sqrt(max(base - two_lr * math.cos(gamma), 0.0))
        rho_2 = math.sqrt(max(base - two_lr * math.cos(self.psi - gamma), 0.0))
        return rho_1, rho_2

    def jacobian(self, gamma):
        """Return (j_1, j_2) in m/rad with rho_dot = J gamma_dot (eqs. 5, 7)."""
        rho_1, rho_2 = self.lengths(gamma)
        lr = self.lam * self.r
        return lr * math.sin(gamma) / rho_1, -lr * math.sin(self.psi - gamma) / rho_2
