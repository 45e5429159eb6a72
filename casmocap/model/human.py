"""The built-in full-body human: 47 DOF, 47 lab-named markers, anthropometry scaled by stature.

Conventions are OpenSim's: Y up, X forward, Z to the subject's right, metres, radians. At ``q = 0``
every body frame is parallel to the world frame, the subject stands upright facing +X with the arms
hanging, thumbs forward (forearms in neutral rotation), feet flat and parallel, and each body's
origin sits at the centre of the joint to its parent. The default posture differs from it in
``pelvis_ty`` (the height of the hip joint centres) and ``arm_add`` (-10 deg: the arms rest
slightly abducted, so that the collision capsules of hands and thighs stay apart). Left-side axes
are the mirror images of the right-side ones, so a coordinate has the same anatomical meaning on
both sides.

Tree and coordinates (sign: what a positive value does):

- ``pelvis`` (root, free; body-fixed Z-X-Y sequence as OpenSim's gait models, singular only at
  ``pelvis_list = +-90 deg``): ``pelvis_tilt`` leans back, ``pelvis_list`` tilts toward the right,
  ``pelvis_rotation`` turns left; ``pelvis_tx/ty/tz`` [m] place the mid-point of the hip centres.
- ``lumbar`` (navel level), ``thorax`` (xiphoid level), ``neck`` (C7/T1), ``head`` (C0/C1):
  ``*_extension`` bends backward, ``*_bending`` to the right, ``*_rotation`` turns left (Z-X-Y).
  The lumbar joint has no rotation: the lumbar spine turns little (about a tenth of the
  thoracolumbar axial rotation, White & Panjabi 1990), and two 3-DOF joints with no marker between
  them could not be told apart in a twist about the line joining them. The head joint has
  ``head_extension`` only.
- ``clavicle_*`` (sternoclavicular, universal): ``clavicle_protraction`` forward, then
  ``clavicle_elevation`` up. ``humerus_*`` (Z-X-Y, flexion first, singular only at 90 deg of
  abduction): ``arm_flex`` forward, ``arm_add`` toward the midline, ``arm_rot`` internal.
  ``ulna_*``: ``elbow_flex``. ``radius_*``: ``pro_sup``, pronation from neutral. ``hand_*``
  (universal): ``wrist_flex`` toward the palm, then ``wrist_dev`` ulnar deviation.
- ``femur_*`` (Z-X-Y): ``hip_flexion``, ``hip_adduction``, ``hip_rotation`` (internal).
  ``tibia_*``: ``knee_angle`` flexion (positive, as in Rajagopal's model; Gait2392's is negative).
  ``foot_*`` (universal): ``ankle_angle`` dorsiflexion, then ``subtalar_angle`` inversion.
  ``toes_*``: ``mtp_angle`` extension.

Segment lengths, masses and centres of mass are de Leva's adjusted Zatsiorsky-Seluyanov values for
males (de Leva 1996, J Biomech 29:1223, Table 4; mean stature 1741 mm), lengths scaled by
``height / 1.741 m``. His head segment includes the neck and his upper trunk the shoulder girdle,
so neck and clavicles are massless; his forearm mass is shared by ulna and radius. The ankle height
(0.039 H) and the hip and chest breadths come from Winter (2009, Biomechanics and Motor Control of
Human Movement, 4th ed., Fig. 4.1, after Drillis & Contini 1966); the hip joint centres from the
regression of Harrington et al. (2007, J Biomech 40:595) on nominal pelvis proportions. The vertex
is at ``height``, at de Leva's vertex-C7 distance from the C7 marker. Marker sites are nominal
lab placements; subject calibration adjusts them.

Observability: pelvis, thigh, shank, foot, thorax, upper arm and head carry 3 or more non-collinear
markers; distal segments of 1-2 DOF carry 1-2; the whole set determines all 47 DOF, even standing.
Weakly observed: the split of trunk motion between the lumbar and thoracic joints (no marker on the
lumbar body: only the thorax position tells them apart), of head motion between neck and head,
``pro_sup`` (two markers close to the forearm axis) and ``mtp_angle`` (one hallux marker near the
joint). A level holding only :data:`PELVIS_FEET_MARKERS` determines the root and, with bent knees,
the legs; with a straight knee it is singular (knee flexion compensated at hip and ankle moves no
pelvis or foot marker to first order).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import ModelError
from casmocap.model import joints
from casmocap.model.elements import (
    GROUND,
    AxisKind,
    Body,
    Capsule,
    Coordinate,
    Joint,
    JointType,
    Marker,
    TransformAxis,
)
from casmocap.model.model import Model
from casmocap.spatial import Transform, axis_vector

#: de Leva's (1996) mean male stature [m]; his segment lengths are scaled by height / this.
REFERENCE_STATURE_M = 1.741
_DEG = np.pi / 180.0

PELVIS_MARKERS = ("LASI", "RASI", "LPSI", "RPSI")
FOOT_MARKERS = ("LHEE", "LTOE", "LMT5", "LHLX", "RHEE", "RTOE", "RMT5", "RHLX")
#: Markers of the first level of the default marker hierarchy (pelvis and feet).
PELVIS_FEET_MARKERS = PELVIS_MARKERS + FOOT_MARKERS
#: The rigid 3-marker head cap (front left, front right, centre back).
HEAD_CAP_MARKERS = ("LFHD", "RFHD", "CBHD")
TRUNK_MARKERS = ("C7", "T10", "CLAV", "STRN")


@dataclass(frozen=True)
class _Segment:
    """One row of de Leva (1996) Table 4, males: length [mm], mass [% body], CoM [% from first]."""

    length_mm: float
    mass_percent: float
    com_percent: float


_HEAD = _Segment(242.9, 6.94, 50.02)  # vertex -> C7 (cervicale); includes the neck
_UPPER_TRUNK = _Segment(170.7, 15.96, 29.99)  # suprasternale -> xiphion
_MIDDLE_TRUNK = _Segment(215.5, 16.33, 45.02)  # xiphion -> omphalion
_LOWER_TRUNK = _Segment(145.7, 11.17, 61.15)  # omphalion -> mid-hip joint centres
_TRUNK = _Segment(603.3, 43.46, 51.38)  # cervicale -> mid-hip (places C7)
_UPPER_ARM = _Segment(281.7, 2.71, 57.72)  # shoulder -> elbow joint centre
_FOREARM = _Segment(268.9, 1.62, 45.74)  # elbow joint centre -> stylion (wrist)
_HAND = _Segment(86.2, 0.61, 79.00)  # wrist -> third metacarpale
_THIGH = _Segment(422.2, 14.16, 40.95)  # hip -> knee joint centre
_SHANK = _Segment(434.0, 4.33, 44.59)  # knee joint centre -> lateral malleolus
_FOOT = _Segment(258.1, 1.37, 44.15)  # heel -> toe tip

# Joint limits [deg] in this model's sign convention. AAOS: normal ranges of the American Academy
# of Orthopaedic Surgeons (Greene & Heckman 1994, The Clinical Measurement of Joint Motion), as
# tabulated by Norkin & White (Measurement of Joint Motion, 4th ed., 2009).
# fmt: off
_LIMITS_DEG = MappingProxyType({
    # AAOS thoracolumbar flexion 80, extension 25, bending 35, shared equally by the lumbar and
    # thoracic joints (clinical norms are not given per region); rotation 45 all thoracic
    "lumbar_extension": (-40.0, 12.5), "lumbar_bending": (-17.5, 17.5),
    "thoracic_extension": (-40.0, 12.5), "thoracic_bending": (-17.5, 17.5),
    "thoracic_rotation": (-45.0, 45.0),
    # AAOS cervical flexion 45, extension 45, bending 45, rotation 60; the C0-C1 share of
    # flexion-extension (25 deg in all: White & Panjabi 1990, Clinical Biomechanics of the Spine,
    # 2nd ed.) goes to the head joint.
    "neck_extension": (-32.5, 32.5), "neck_bending": (-45.0, 45.0),
    "neck_rotation": (-60.0, 60.0), "head_extension": (-12.5, 12.5),
    # sternoclavicular retraction 30 / protraction 20, depression 10 / elevation 45 (Neumann 2010,
    # Kinesiology of the Musculoskeletal System, 2nd ed., ch. 5)
    "clavicle_protraction": (-30.0, 20.0), "clavicle_elevation": (-10.0, 45.0),
    # AAOS shoulder extension 60 / flexion 180, external 90 / internal rotation 70. Abduction stops
    # at 120 deg as in Rajagopal et al. 2016 (IEEE TBME 63:2068): past 90 deg the flexion-first
    # sequence crosses its singularity, and elevation beyond is reached through flexion.
    "arm_flex": (-60.0, 180.0), "arm_add": (-120.0, 30.0), "arm_rot": (-90.0, 70.0),
    "elbow_flex": (0.0, 150.0),  # AAOS
    "pro_sup": (-80.0, 80.0),  # AAOS supination 80 / pronation 80 from neutral
    "wrist_flex": (-70.0, 80.0),  # AAOS extension 70 / flexion 80
    "wrist_dev": (-20.0, 30.0),  # AAOS radial 20 / ulnar 30
    # AAOS hip extension 30 / flexion 120, abduction 45 / adduction 30, rotation 45 each way
    "hip_flexion": (-30.0, 120.0), "hip_adduction": (-45.0, 30.0), "hip_rotation": (-45.0, 45.0),
    "knee_angle": (0.0, 135.0),  # AAOS
    "ankle_angle": (-50.0, 20.0),  # AAOS plantarflexion 50 / dorsiflexion 20
    "subtalar_angle": (-15.0, 35.0),  # AAOS foot eversion 15 / inversion 35
    "mtp_angle": (-45.0, 70.0),  # AAOS first MTP flexion 45 / extension 70
})
# The arms rest 10 deg abducted, so that hands and forearms clear the thighs and hips.
_DEFAULTS_DEG = MappingProxyType({"arm_add": -10.0})

# Capsule radii [fraction of stature]: girth / (2 pi) of rounded adult male girths at 1.75 m (thigh
# 49 cm, calf 35, upper arm 30, forearm 25, neck 38), half the depth of the trunk (pelvis 21 cm,
# abdomen and chest 23) and half the head breadth (15.5 cm). Trunk capsules lie across the body
# with their ends inside Winter's hip breadth (0.191 H) and a chest breadth of 0.18 H.
_RADIUS = MappingProxyType({
    "pelvis": 0.060, "lumbar": 0.065, "thorax": 0.060, "neck": 0.034, "head": 0.045,
    "clavicle": 0.012, "humerus": 0.027, "ulna": 0.023, "hand": 0.017,
    "femur": 0.045, "tibia": 0.032, "foot": 0.022, "toes": 0.012,
})


@dataclass(frozen=True)
class _Row:
    """One body: its parent, de Leva segment (None: massless), joint, coordinates, axes, markers.

    Axes are ``'x'``, ``'-x'``, ... of the right side (or midline); the left side mirrors them.
    Markers of a sided row are written without their ``L``/``R`` prefix.
    """

    body: str
    parent: str
    segment: _Segment | None
    joint: str
    joint_type: JointType
    coordinates: tuple[str, ...]
    axes: tuple[str, ...]
    markers: tuple[str, ...] = ()


# de Leva's forearm, its mass shared by ulna and radius (centre of mass on the pronation axis)
_HALF_FOREARM = _Segment(_FOREARM.length_mm, _FOREARM.mass_percent / 2, _FOREARM.com_percent)
_BALL, _HINGE, _UNIVERSAL = JointType.BALL, JointType.HINGE, JointType.UNIVERSAL
_SPINE = ("extension", "bending", "rotation")
_MIDLINE_ROWS = (
    _Row("lumbar", "pelvis", _MIDDLE_TRUNK, "lumbar", _UNIVERSAL,
         ("lumbar_extension", "lumbar_bending"), ("z", "x")),
    _Row("thorax", "lumbar", _UPPER_TRUNK, "thoracic", _BALL,
         tuple(f"thoracic_{c}" for c in _SPINE), ("z", "x", "y"), TRUNK_MARKERS),
    _Row("neck", "thorax", None, "neck", _BALL,
         tuple(f"neck_{c}" for c in _SPINE), ("z", "x", "y")),
    _Row("head", "neck", _HEAD, "head", _HINGE, ("head_extension",), ("z",), HEAD_CAP_MARKERS),
)
_SIDE_ROWS = (
    _Row("clavicle", "thorax", None, "sternoclavicular", _UNIVERSAL,
         ("clavicle_protraction", "clavicle_elevation"), ("y", "-x"), ("SHO",)),
    _Row("humerus", "clavicle", _UPPER_ARM, "shoulder", _BALL, ("arm_flex", "arm_add", "arm_rot"),
         ("z", "x", "y"), ("UPA", "ELB", "ELBM")),
    _Row("ulna", "humerus", _HALF_FOREARM, "elbow", _HINGE, ("elbow_flex",), ("z",), ("WRB",)),
    # pronation about the elbow-wrist joint-centre line (a simplified radio-ulnar axis)
    _Row("radius", "ulna", _HALF_FOREARM, "radioulnar", _HINGE, ("pro_sup",), ("y",),
         ("FRM", "WRA")),
    _Row("hand", "radius", _HAND, "wrist", _UNIVERSAL, ("wrist_flex", "wrist_dev"), ("x", "-z"),
         ("FIN",)),
    _Row("femur", "pelvis", _THIGH, "hip", _BALL, ("hip_flexion", "hip_adduction", "hip_rotation"),
         ("z", "x", "y"), ("THI", "KNE", "KNM")),
    _Row("tibia", "femur", _SHANK, "knee", _HINGE, ("knee_angle",), ("-z",), ("TIB", "ANK", "MED")),
    _Row("foot", "tibia", _FOOT, "ankle", _UNIVERSAL, ("ankle_angle", "subtalar_angle"),
         ("z", "x"), ("HEE", "TOE", "MT5")),
    _Row("toes", "foot", None, "mtp", _HINGE, ("mtp_angle",), ("z",), ("HLX",)),
)
# fmt: on


@dataclass(frozen=True)
class HumanDimensions:
    """Segment lengths [m] of the built-in human for a stature (see the module docstring).

    Attributes:
        height: stature [m]; mass: body mass [kg].
        thigh, shank: hip-knee and knee-ankle joint-centre distances [m].
        foot: heel to toe tip [m]; ankle_height: ankle joint centre above the floor [m].
        upper_arm, forearm: shoulder-elbow and elbow-wrist joint-centre distances [m].
        hand: wrist to third metacarpal head [m]; hand_length: wrist to fingertip [m].
        hip_width, shoulder_width: distance between the two hip / shoulder joint centres [m].
    """

    height: float
    mass: float
    thigh: float
    shank: float
    foot: float
    ankle_height: float
    upper_arm: float
    forearm: float
    hand: float
    hand_length: float
    hip_width: float
    shoulder_width: float


def _check(height: float, mass: float) -> None:
    if not (np.isfinite(height) and 0.5 <= height <= 2.5):
        raise ModelError(
            f"height {height} is not a stature in metres (0.5-2.5 m): give it in metres, "
            "e.g. human(height=1.75)",
            element="height",
        )
    if not (np.isfinite(mass) and 10.0 <= mass <= 300.0):
        raise ModelError(
            f"mass {mass} kg is outside 10-300 kg: give it in kilograms", element="mass"
        )


def _fraction(segment: _Segment) -> float:
    """de Leva's segment length as a fraction of stature."""
    return segment.length_mm / (1000.0 * REFERENCE_STATURE_M)


def human_dimensions(height: float = 1.75, mass: float = 75.0) -> HumanDimensions:
    """Segment lengths [m] of :func:`human` for a stature [m] and body mass [kg]."""
    _check(height, mass)
    p = _landmarks(height)
    return HumanDimensions(
        height=height,
        mass=mass,
        thigh=_fraction(_THIGH) * height,
        shank=_fraction(_SHANK) * height,
        foot=_fraction(_FOOT) * height,
        ankle_height=float(p["o_foot"][1]),
        upper_arm=_fraction(_UPPER_ARM) * height,
        forearm=_fraction(_FOREARM) * height,
        hand=_fraction(_HAND) * height,
        hand_length=0.108 * height,  # Winter (2009) Fig. 4.1: wrist to fingertip
        hip_width=2.0 * float(p["o_femur"][2]),
        shoulder_width=2.0 * float(p["o_humerus"][2]),
    )


def _landmarks(height: float) -> dict[str, NDArray[np.float64]]:
    """Positions [m] in world at q = 0 of the midline and right-side sites.

    Keys: ``o_<body>`` (origin), ``com_<body>``, ``cap0_<body>``/``cap1_<body>`` (capsule ends),
    and the markers (right-side names).
    """
    mm = 0.001 / REFERENCE_STATURE_M  # a de Leva-scale millimetre, as a fraction of stature
    r = _RADIUS
    # vertical stack [fraction of H]: Winter's ankle height, then de Leva's lengths
    y_ankle = 0.039
    y_knee = y_ankle + _fraction(_SHANK)
    y_hip = y_knee + _fraction(_THIGH)
    y_navel = y_hip + _fraction(_LOWER_TRUNK)
    y_xiphoid = y_navel + _fraction(_MIDDLE_TRUNK)
    y_jugular = y_xiphoid + _fraction(_UPPER_TRUNK)
    y_c7, x_c7 = y_hip + _fraction(_TRUNK), -0.065
    x_vertex = x_c7 + float(np.sqrt(_fraction(_HEAD) ** 2 - (1.0 - y_c7) ** 2))
    # pelvis: nominal inter-ASIS width 0.14 H and depth 0.09 H; Harrington et al. (2007) place the
    # hip centre 0.24 PD + 9.9 mm behind, 0.30 PW + 10.9 mm below, 0.33 PW + 7.3 mm lateral to the
    # mid-ASIS (their millimetres scaled with stature)
    pw, pd = 0.14, 0.09
    z_hip = 0.33 * pw + 7.3 * mm
    x_asis, y_asis = 0.24 * pd + 9.9 * mm, y_hip + 0.30 * pw + 10.9 * mm
    # shoulder centre 2.5 cm (at 1.75 m) below Winter's acromion height 0.818 H
    x_gh, y_gh, z_gh = -0.015, 0.793, 0.100
    y_elbow = y_gh - _fraction(_UPPER_ARM)
    y_wrist = y_elbow - _fraction(_FOREARM)
    y_met3 = y_wrist - _fraction(_HAND)
    y_tip = y_wrist - 0.108  # Winter: hand length 0.108 H
    # foot: ankle above 25 % of de Leva's heel-toe length, metatarsal heads at 72 %
    foot = _fraction(_FOOT)
    x_heel, x_mtp, x_tip = -0.25 * foot, 0.47 * foot, 0.75 * foot

    def com(a: tuple, b: tuple, segment: _Segment) -> tuple:
        w = segment.com_percent / 100.0
        return tuple(ai + w * (bi - ai) for ai, bi in zip(a, b))

    # trunk centres of mass: de Leva's longitudinal position, at mid-depth
    # fmt: off
    f = {
        "o_pelvis": (0, y_hip, 0), "com_pelvis": (0, com((y_navel,), (y_hip,), _LOWER_TRUNK)[0], 0),
        "cap0_pelvis": (-0.02, y_hip + 0.03, -0.0955 + r["pelvis"]),
        "cap1_pelvis": (-0.02, y_hip + 0.03, 0.0955 - r["pelvis"]),
        # lumbar lordosis: the L3/L4 centre lies ahead of the T10/T11 centre (1.5 cm at 1.75 m)
        "o_lumbar": (-0.02, y_navel, 0),
        "com_lumbar": (-0.01, com((y_xiphoid,), (y_navel,), _MIDDLE_TRUNK)[0], 0),
        "cap0_lumbar": (-0.04, y_navel + 0.06, r["lumbar"] - 0.09),
        "cap1_lumbar": (-0.04, y_navel + 0.06, 0.09 - r["lumbar"]),
        "o_thorax": (-0.035, y_xiphoid, 0),
        "com_thorax": (-0.01, com((y_jugular,), (y_xiphoid,), _UPPER_TRUNK)[0], 0),
        "cap0_thorax": (-0.04, y_xiphoid + 0.06, -0.01),
        "cap1_thorax": (-0.04, y_xiphoid + 0.06, 0.01),
        "o_neck": (-0.03, y_c7 - 0.005, 0), "com_neck": (-0.03, y_c7 - 0.005, 0),
        "cap0_neck": (-0.03, y_c7 - 0.005, 0), "cap1_neck": (-0.02, 0.925, 0),
        "o_head": (-0.02, 0.925, 0), "com_head": com((x_vertex, 1.0, 0), (x_c7, y_c7, 0), _HEAD),
        "cap0_head": (x_vertex - 0.005, 0.915, 0),
        "cap1_head": (x_vertex - 0.005, 1 - r["head"], 0),
        "C7": (x_c7, y_c7, 0), "T10": (-0.075, y_xiphoid + 0.005, 0), "CLAV": (0.02, y_jugular, 0),
        "STRN": (0.05, y_xiphoid, 0), "LFHD": (x_vertex + 0.05, 0.96, -0.03),
        "RFHD": (x_vertex + 0.05, 0.96, 0.03), "CBHD": (x_vertex - 0.06, 0.955, 0),
        "RASI": (x_asis, y_asis, pw / 2), "RPSI": (x_asis - pd, y_asis, 0.026),
        # right arm
        "o_clavicle": (0.015, y_jugular, 0.012), "com_clavicle": (0.015, y_jugular, 0.012),
        "cap0_clavicle": (0.015, y_jugular, 0.012), "cap1_clavicle": (-0.02, 0.818, 0.115),
        "RSHO": (-0.02, 0.818, 0.115),
        "o_humerus": (x_gh, y_gh, z_gh),
        "com_humerus": com((x_gh, y_gh, z_gh), (x_gh, y_elbow, z_gh), _UPPER_ARM),
        "cap0_humerus": (x_gh, y_gh, z_gh), "cap1_humerus": (x_gh, y_elbow, z_gh),
        "RUPA": (x_gh - 0.01, (y_gh + y_elbow) / 2, z_gh + 0.03),
        "RELB": (x_gh, y_elbow, z_gh + 0.02), "RELBM": (x_gh, y_elbow, z_gh - 0.02),
        "o_ulna": (x_gh, y_elbow, z_gh),
        "com_ulna": com((x_gh, y_elbow, z_gh), (x_gh, y_wrist, z_gh), _FOREARM),
        "cap0_ulna": (x_gh, y_elbow, z_gh), "cap1_ulna": (x_gh, y_wrist, z_gh),
        "RWRB": (x_gh - 0.016, y_wrist, z_gh),
        "o_radius": (x_gh, y_elbow, z_gh),
        "com_radius": com((x_gh, y_elbow, z_gh), (x_gh, y_wrist, z_gh), _FOREARM),
        "RFRM": (x_gh, y_elbow - 0.6 * _fraction(_FOREARM), z_gh + 0.022),
        "RWRA": (x_gh + 0.016, y_wrist, z_gh),
        "o_hand": (x_gh, y_wrist, z_gh),
        "com_hand": com((x_gh, y_wrist, z_gh), (x_gh, y_met3, z_gh), _HAND),
        "cap0_hand": (x_gh, y_wrist, z_gh), "cap1_hand": (x_gh, y_tip + r["hand"], z_gh),
        "RFIN": (x_gh + 0.01, y_met3, z_gh + 0.01),
        # right leg
        "o_femur": (0, y_hip, z_hip),
        "com_femur": com((0, y_hip, z_hip), (0, y_knee, z_hip), _THIGH),
        "cap0_femur": (0, y_hip, z_hip), "cap1_femur": (0, y_knee, z_hip),
        "RTHI": (0, (y_hip + y_knee) / 2, z_hip + 0.045),
        "RKNE": (0, y_knee, z_hip + 0.0287), "RKNM": (0, y_knee, z_hip - 0.0287),
        "o_tibia": (0, y_knee, z_hip),
        "com_tibia": com((0, y_knee, z_hip), (0, y_ankle, z_hip), _SHANK),
        "cap0_tibia": (0, y_knee, z_hip), "cap1_tibia": (0, y_ankle, z_hip),
        "RTIB": (0.01, (y_knee + y_ankle) / 2, z_hip + 0.032),
        "RANK": (-0.002, y_ankle, z_hip + 0.021), "RMED": (0.004, y_ankle + 0.004, z_hip - 0.019),
        # de Leva's foot centre of mass is on the heel-toe line; raised to half the ankle height
        "o_foot": (0, y_ankle, z_hip),
        "com_foot": com((x_heel, y_ankle / 2, z_hip), (x_tip, y_ankle / 2, z_hip), _FOOT),
        "cap0_foot": (x_heel + r["foot"], r["foot"], z_hip), "cap1_foot": (x_mtp, r["foot"], z_hip),
        "RHEE": (x_heel, 0.022, z_hip), "RTOE": (x_mtp, 0.02, z_hip - 0.005),
        "RMT5": (0.40 * foot, 0.012, z_hip + 0.025),
        "o_toes": (x_mtp, 0.012, z_hip), "com_toes": (x_mtp, 0.012, z_hip),
        "cap0_toes": (x_mtp, r["toes"], z_hip), "cap1_toes": (x_tip - r["toes"], r["toes"], z_hip),
        "RHLX": (0.66 * foot, 0.014, z_hip - 0.012),
    }
    # fmt: on
    return {k: np.array(v, dtype=float) * height for k, v in f.items()}


_MIRROR_POINT = np.array([1.0, 1.0, -1.0])


def _axis(spec: str, left: bool) -> NDArray[np.float64]:
    """Unit vector of ``'x'``, ``'-y'``, ...; on the left side the axis of the mirrored rotation."""
    a = -axis_vector(spec[1]) if spec.startswith("-") else axis_vector(spec)
    return a * np.array([-1.0, -1.0, 1.0]) if left else a


def _limits(coordinate: str) -> tuple[float, float]:
    lo, hi = _LIMITS_DEG[_base(coordinate)]
    return lo * _DEG, hi * _DEG


def _base(coordinate: str) -> str:
    return coordinate[:-2] if coordinate.endswith(("_r", "_l")) else coordinate


def _joint(
    row: _Row, suffix: str, left: bool, frame: Transform
) -> tuple[Joint, tuple[Coordinate, ...]]:
    """The joint of a row through the constructors of :mod:`casmocap.model.joints`."""
    child, parent = row.body + suffix, row.parent + (suffix if row.parent in _SIDED else "")
    names = [c + suffix for c in row.coordinates]
    ranges = [_limits(n) for n in names]
    defaults = [_DEFAULTS_DEG.get(_base(n), 0.0) * _DEG for n in names]
    axes = [_axis(a, left) for a in row.axes]
    name = row.joint + suffix
    if row.joint_type is JointType.HINGE:
        return joints.hinge(name, parent, child, names[0], axis=axes[0], range=ranges[0],
                            default=defaults[0], frame_in_parent=frame)  # fmt: skip
    if row.joint_type is JointType.UNIVERSAL:
        return joints.universal(name, parent, child, names, axes=(axes[0], axes[1]), ranges=ranges,
                                defaults=defaults, frame_in_parent=frame)  # fmt: skip
    if all(len(a) == 1 for a in row.axes) and not left:
        return joints.ball(name, parent, child, names, sequence="".join(row.axes), ranges=ranges,
                           defaults=defaults, frame_in_parent=frame)  # fmt: skip
    # joints.ball names its axes by letter: a mirrored (left) ball joint is written out here
    rotations = tuple(TransformAxis(AxisKind.ROTATION, a, (n,)) for a, n in zip(axes, names))
    coords = tuple(Coordinate(n, r, d) for n, r, d in zip(names, ranges, defaults))
    return Joint(name, parent, child, JointType.BALL, rotations, frame, Transform.identity(),
                 tuple(names)), coords  # fmt: skip


_SIDED = frozenset(row.body for row in _SIDE_ROWS)


def human(height: float = 1.75, mass: float = 75.0, *, name: str = "casmocap_human") -> Model:
    """The built-in full-body model (47 DOF, 47 markers) for a stature and a body mass.

    Args:
        height: stature [m], 0.5-2.5.
        mass: body mass [kg], distributed over the segments by de Leva's percentages.
        name: the model's name.

    Returns:
        A Y-up :class:`Model`; see the module docstring for coordinates, signs and sources.

    Raises:
        ModelError: a height not in metres or an implausible mass.
    """
    _check(height, mass)
    right = _landmarks(height)
    left = {k: v * _MIRROR_POINT for k, v in right.items()}
    origins: dict[str, NDArray[np.float64]] = {}
    bodies: list[Body] = []
    built: list[tuple[Joint, tuple[Coordinate, ...]]] = []
    markers: list[Marker] = []

    def add(
        row: _Row | None, body: str, suffix: str, points: dict[str, NDArray[np.float64]]
    ) -> None:
        at = points[f"o_{body}"]
        origins[body + suffix] = at
        proxies: tuple[Capsule, ...] = ()
        if f"cap0_{body}" in points:
            ends = points[f"cap0_{body}"] - at, points[f"cap1_{body}"] - at
            proxies = (Capsule(ends[0], ends[1], _RADIUS[body] * height),)
        segment = _LOWER_TRUNK if row is None else row.segment
        body_mass = 0.0 if segment is None else mass * segment.mass_percent / 100.0
        bodies.append(Body(body + suffix, body_mass, points[f"com_{body}"] - at, proxies=proxies))
        if row is not None:
            parent = row.parent + (suffix if row.parent in _SIDED else "")
            frame = Transform.from_xyz(at - origins[parent])
            built.append(_joint(row, suffix, suffix == "_l", frame))
            prefix = {"": "", "_r": "R", "_l": "L"}[suffix]
            for m in row.markers:
                site = m if not suffix else "R" + m
                markers.append(Marker(prefix + m, body + suffix, points[site] - at))

    add(None, "pelvis", "", right)
    built.append(joints.free(
        "ground_pelvis", GROUND, "pelvis",
        ["pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz"],
        rotation_sequence="zxy",
        rotation_ranges=((-np.pi, np.pi), (-np.pi / 2, np.pi / 2), (-np.pi, np.pi)),
        translation_ranges=((-10.0, 10.0),) * 3,
        defaults=(0, 0, 0, 0, float(right["o_pelvis"][1]), 0),
    ))  # fmt: skip
    for m, points in (("R", right), ("L", left)):
        markers += [
            Marker(m + s, "pelvis", points["R" + s] - right["o_pelvis"]) for s in ("ASI", "PSI")
        ]
    for row in _MIDLINE_ROWS:
        add(row, row.body, "", right)
    for suffix, points in (("_r", right), ("_l", left)):
        for row in _SIDE_ROWS:
            add(row, row.body, suffix, points)
    coordinates = tuple(c for _, cs in built for c in cs)
    return Model(name, tuple(bodies), tuple(j for j, _ in built), coordinates, tuple(markers))
