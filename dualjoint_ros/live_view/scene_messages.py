"""
foxglove.SceneUpdate messages (protobuf, through the foxglove SDK) from the scene's entities.

No rclpy here: the live view publishes these on its ``/dualjoint/scene`` channel, and anything
that records MCAP can write the same bytes with ``scene_schema()``.
"""

from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    KeyValuePair,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from dualjoint_ros.live_view.scene import FRAME

__all__ = ['scene_schema', 'scene_update']

_KINDS = {'cube': (CubePrimitive, 'cubes'), 'cylinder': (CylinderPrimitive, 'cylinders'),
          'sphere': (SpherePrimitive, 'spheres')}
TEXT_HEIGHT = 0.03  # m, labels float this far above their shape
LIFETIME = Duration(2)  # an entity not refreshed for 2 s disappears (the view stopped)


def _pose(position, orientation):
    x, y, z = position
    qx, qy, qz, qw = orientation
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _color(rgba):
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def _entity(entity, timestamp):
    lists = {'cubes': [], 'cylinders': [], 'spheres': []}
    for primitive in entity.primitives:
        cls, key = _KINDS[primitive.kind]
        x, y, z = primitive.size
        lists[key].append(cls(pose=_pose(primitive.position, primitive.orientation),
                              size=Vector3(x=x, y=y, z=z), color=_color(primitive.color)))
    texts = []
    if entity.text and entity.primitives:
        px, py, pz = entity.primitives[-1].position
        texts.append(TextPrimitive(pose=_pose((px, py, pz + TEXT_HEIGHT), (0.0, 0.0, 0.0, 1.0)),
                                   billboard=True, font_size=12.0, scale_invariant=True,
                                   color=_color((1.0, 1.0, 1.0, 1.0)), text=entity.text))
    return SceneEntity(
        timestamp=timestamp, frame_id=FRAME, id=entity.id, lifetime=LIFETIME,
        metadata=[KeyValuePair(key=k, value=v) for k, v in entity.metadata.items()],
        texts=texts, **lists)


def scene_update(entities, stamp_ns, names=None):
    """
    Return the SceneUpdate that replaces every entity of the scene at stamp_ns.

    names: the entity ids drawn before; those missing now are deleted (a crank whose angle
    went stale disappears at once rather than after its lifetime).
    """
    from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType

    sec, nsec = divmod(int(stamp_ns), 10**9)
    timestamp = Timestamp(sec, nsec)
    now = {entity.id for entity in entities}
    deletions = [SceneEntityDeletion(timestamp=timestamp, type=SceneEntityDeletionType.MatchingId,
                                     id=name) for name in sorted(set(names or ()) - now)]
    return SceneUpdate(deletions=deletions,
                       entities=[_entity(entity, timestamp) for entity in entities])


def scene_schema():
    """Return the foxglove SDK's Schema of SceneUpdate (protobuf FileDescriptorSet)."""
    return SceneUpdate.get_schema()
