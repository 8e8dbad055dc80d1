"""Soft tactile sensor: point-cloud featurisation and a simulated sensor (seed 001, Section IV).

* :mod:`~contacthmm.tactile.features` -- deformed points, centroid, principal variances and
  vectors of a membrane reading, in the world frame (:func:`extract_features`,
  :func:`extract_features_batch`, :class:`TactileFeatures`).
* :mod:`~contacthmm.tactile.primitives` -- solids for analytic ray casting (plane, sphere,
  cylinder, capsule, box, bent tube, scene) and rigid-pose helpers.
* :mod:`~contacthmm.tactile.sensor` -- :class:`SoftTactileSensor`, a depth camera inside a
  hemispherical membrane, producing the organised clouds the features take.

The seed's two LfD tasks live beside them (import them directly; they pull in the LfD code):
:mod:`~contacthmm.tactile.world` (kinematic end effector at 5 Hz, objects on a table),
:mod:`~contacthmm.tactile.scenes`, :mod:`~contacthmm.tactile.teacher` (scripted
demonstrators), :mod:`~contacthmm.tactile.tasks` (``run_edge_following``, ``run_mixed``),
:mod:`~contacthmm.tactile.figures` and :mod:`~contacthmm.tactile.report`.
"""

from contacthmm.tactile.features import (
    DEFORMATION_THRESHOLD,
    EDGE_FOLLOWING_SPEC,
    MANIPULATION_SPEC,
    TactileFeatures,
    TactileFeatureSeries,
    deformation_mask,
    extract_features,
    extract_features_batch,
    feature_names,
)
from contacthmm.tactile.primitives import (
    BentTube,
    Box,
    Capsule,
    Cylinder,
    Plane,
    Primitive,
    Scene,
    Sphere,
    apply_pose,
    as_pose,
    as_rotation,
    as_scene,
    make_pose,
)
from contacthmm.tactile.sensor import (
    CAMERA_HEIGHT,
    CAMERA_WIDTH,
    MAX_PENETRATION,
    MEMBRANE_RADIUS,
    SENSOR_NOISE_STD,
    SoftTactileSensor,
    hemisphere_directions,
    palm_down_pose,
)

__all__ = [
    "DEFORMATION_THRESHOLD",
    "EDGE_FOLLOWING_SPEC",
    "MANIPULATION_SPEC",
    "TactileFeatures",
    "TactileFeatureSeries",
    "deformation_mask",
    "extract_features",
    "extract_features_batch",
    "feature_names",
    "BentTube",
    "Box",
    "Capsule",
    "Cylinder",
    "Plane",
    "Primitive",
    "Scene",
    "Sphere",
    "apply_pose",
    "as_pose",
    "as_rotation",
    "as_scene",
    "make_pose",
    "CAMERA_HEIGHT",
    "CAMERA_WIDTH",
    "MAX_PENETRATION",
    "MEMBRANE_RADIUS",
    "SENSOR_NOISE_STD",
    "SoftTactileSensor",
    "hemisphere_directions",
    "palm_down_pose",
]
