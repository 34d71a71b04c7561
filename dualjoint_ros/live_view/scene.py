"""
The joint as a 3D scene: base, crank, the two actuators coloured by health, the reference ghost.

Pure Python (no rclpy, no message types): the node feeds it plain values.  The mechanism is the
one of eqs. (1)-(2) (core/geometry.py): the joint axis is the z axis through the origin; the
crank of arm r points at the joint angle gamma from the x axis, so its tip is
P = r (cos gamma, sin gamma, 0); actuator 1 runs from the fixed anchor A1 = lambda (1, 0, 0) and
actuator 2 from A2 = lambda (cos psi, sin psi, 0) to P, lambda = r + k.  Then
|A1 - P| = rho_1 and |A2 - P| = rho_2 of eqs. (1)-(2), and at gamma = 0 actuator 1 has its
shortest length k.

Health comes from the nodes' /diagnostics: the fusion's ``sensor_1_healthy`` /
``sensor_2_healthy`` (length sensors) and the allocator's ``failed_actuators``.
"""

from dataclasses import dataclass, field
import math

__all__ = ['ActuatorHealth', 'COLORS', 'Entity', 'Primitive', 'actuator_health', 'anchors',
           'joint_scene', 'DIAGNOSTICS_MAX_AGE_NS']

FRAME = 'dualjoint_base'
DIAGNOSTICS_MAX_AGE_NS = 3_000_000_000  # diagnostics older than this: health unknown
COLORS = {
    'healthy': (0.20, 0.70, 0.30, 1.0),
    'sensor_fault': (1.00, 0.60, 0.00, 1.0),
    'actuator_fault': (0.90, 0.10, 0.10, 1.0),
    'unknown': (0.55, 0.55, 0.55, 1.0),
    'base': (0.35, 0.38, 0.42, 1.0),
    'crank': (0.15, 0.35, 0.80, 1.0),
    'ghost': (0.60, 0.80, 1.00, 0.35),
}
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class ActuatorHealth:
    """Health of one actuator and its length sensor: state is a COLORS key, reason a text."""

    state: str = 'unknown'
    reason: str = 'no diagnostics yet'

    @property
    def color(self):
        """Return the (r, g, b, a) colour of this state."""
        return COLORS[self.state]


@dataclass(frozen=True)
class Primitive:
    """One shape: kind 'cube', 'cylinder' or 'sphere'; a pose, a size (m) and a colour."""

    kind: str
    position: tuple
    orientation: tuple
    size: tuple
    color: tuple


@dataclass(frozen=True)
class Entity:
    """One scene entity (replaced as a whole by the next update with the same id)."""

    id: str
    primitives: tuple
    text: str = ''
    metadata: dict = field(default_factory=dict)


def anchors(geometry):
    """Return the fixed anchors A1, A2 of the two actuators (m)."""
    lam = geometry.lam
    return (lam, 0.0, 0.0), (lam * math.cos(geometry.psi), lam * math.sin(geometry.psi), 0.0)


def crank_tip(geometry, gamma):
    """Return the crank tip P at joint angle gamma (m)."""
    return geometry.r * math.cos(gamma), geometry.r * math.sin(gamma), 0.0


def _about_z(angle):
    return 0.0, 0.0, math.sin(angle / 2.0), math.cos(angle / 2.0)


def _z_onto(direction):
    """Return the unit quaternion turning the z axis onto direction (a non-zero vector)."""
    norm = math.sqrt(sum(c * c for c in direction))
    dx, dy, dz = (c / norm for c in direction)
    if dz < -1.0 + 1e-12:
        return 1.0, 0.0, 0.0, 0.0
    x, y, z, w = -dy, dx, 0.0, 1.0 + dz
    n = math.sqrt(x * x + y * y + w * w)
    return x / n, y / n, z / n, w / n


def _segment(kind, start, end, width, color):
    """Return a cylinder or cube from start to end (its z axis along the segment)."""
    direction = tuple(b - a for a, b in zip(start, end))
    length = math.sqrt(sum(c * c for c in direction))
    centre = tuple((a + b) / 2.0 for a, b in zip(start, end))
    return Primitive(kind, centre, _z_onto(direction), (width, width, length), color)


def _crank(geometry, gamma, color, width):
    tip = crank_tip(geometry, gamma)
    return (_segment('cube', (0.0, 0.0, 0.0), tip, width, color),
            Primitive('sphere', tip, _IDENTITY, (1.4 * width,) * 3, color))


def joint_scene(geometry, gamma, reference, health):
    """
    Return the entities of the scene for joint angle gamma and reference angle (rad or None).

    health is a pair of ActuatorHealth; a non-finite or missing gamma draws no crank and no
    actuators (only the base), so a stale or broken reading is never shown as a position.
    """
    r = geometry.r
    width = 0.25 * r
    a1, a2 = anchors(geometry)
    base = [Primitive('cylinder', (0.0, 0.0, 0.0), _IDENTITY, (0.5 * r, 0.5 * r, 1.5 * width),
                      COLORS['base'])]
    base += [Primitive('cube', anchor, _IDENTITY, (1.5 * width,) * 3, COLORS['base'])
             for anchor in (a1, a2)]
    entities = [Entity('base', tuple(base))]
    if gamma is not None and math.isfinite(gamma):
        tip = crank_tip(geometry, gamma)
        entities.append(Entity('crank', _crank(geometry, gamma, COLORS['crank'], width),
                               text=f'gamma {math.degrees(gamma):.2f} deg',
                               metadata={'gamma_rad': f'{gamma:.6g}'}))
        for index, (anchor, state) in enumerate(zip((a1, a2), health), start=1):
            cylinder = _segment('cylinder', anchor, tip, 0.6 * width, state.color)
            entities.append(Entity(
                f'actuator_{index}', (cylinder,),
                text=f'actuator {index}: {state.state}',
                metadata={'state': state.state, 'reason': state.reason}))
    if reference is not None and math.isfinite(reference):
        entities.append(Entity('reference', _crank(geometry, reference, COLORS['ghost'], width),
                               text=f'reference {math.degrees(reference):.2f} deg',
                               metadata={'reference_rad': f'{reference:.6g}'}))
    return entities


def actuator_health(statuses, namespace='/', now_ns=None):
    """
    Return (health of actuator 1, of actuator 2) from the latest diagnostics of the nodes.

    statuses maps a node's full name to (stamp_ns, level, message, key/values) as received;
    the fusion (``<namespace>/sensor_fusion``) reports the length sensors and the allocator
    (``<namespace>/force_allocator``) the failed actuators.  An actuator fault outranks a
    sensor fault; with neither report (or both older than DIAGNOSTICS_MAX_AGE_NS at now_ns)
    the health is unknown.
    """
    prefix = '' if namespace in ('', '/') else namespace.rstrip('/')

    def fresh(node):
        status = statuses.get(f'{prefix}/{node}')
        if status is None:
            return None
        if now_ns is not None and now_ns - status[0] > DIAGNOSTICS_MAX_AGE_NS:
            return None
        return status

    fusion, allocator = fresh('sensor_fusion'), fresh('force_allocator')
    result = []
    for index in (1, 2):
        name = f'actuator_{index}'
        if allocator is None and fusion is None:
            result.append(ActuatorHealth())
            continue
        if allocator is not None:
            failed = [n.strip() for n in allocator[3].get('failed_actuators', '').split(',')]
            if name in failed:
                reason = allocator[3].get(f'fault_{index}', allocator[2])
                result.append(ActuatorHealth('actuator_fault', reason))
                continue
        if fusion is not None:
            value = fusion[3].get(f'sensor_{index}_healthy')
            if value == 'False':
                result.append(ActuatorHealth('sensor_fault', fusion[2]))
                continue
            if value is None:
                result.append(ActuatorHealth('unknown', f'sensor_fusion: {fusion[2]}'))
                continue
        if allocator is None or fusion is None:
            missing = 'force_allocator' if allocator is None else 'sensor_fusion'
            result.append(ActuatorHealth('unknown', f'no recent diagnostics from {missing}'))
            continue
        result.append(ActuatorHealth('healthy', 'sensor and actuator healthy'))
    return tuple(result)
