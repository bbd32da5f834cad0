"""Cited parameter tables for the anatomy that SMS-Human adds to MyoFullBody.

Everything here is plain data (no MuJoCo calls); :mod:`sms.envs.body.anatomy`
turns it into MjSpec elements.  Units are SI (m, N, rad, kg) unless a field
name says otherwise.

Coordinate conventions (all MyoFullBody segment frames follow OpenSim):
``x`` anterior, ``y`` superior, ``z`` to the subject's right.  Attachment points
are given for the RIGHT side; the left side is the mirror image ``z -> -z`` in
the mirrored segment's own frame (MyoFullBody's left segments are built that
way; ``tests/test_anatomy.py`` checks the symmetry in world coordinates).

Points on the cervical column (body ``neck``) and on the skull (body ``head``)
are both written in the HEAD frame, whose origin lies at the top of the atlas
(occipito-atlantal level); the builder converts them for the ``neck`` body.

Where a number is not taken from a source but chosen (calibrated) to make the
model behave, the comment says "calibrated" and gives the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]

# ---------------------------------------------------------------------------
# References (short keys used in the tables below)
# ---------------------------------------------------------------------------
REFERENCES: dict[str, str] = {
    "vasavada1998": (
        "Vasavada AN, Li S, Delp SL (1998). Influence of muscle morphometry and "
        "moment arms on the moment-generating capacity of human neck muscles. "
        "Spine 23(4):412-422."
    ),
    "mortensen2018": (
        "Mortensen JD, Vasavada AN, Merryweather AS (2018). The inclusion of hyoid "
        "muscles improve moment generating capacity and dynamic simulations in "
        "musculoskeletal models of the head and neck. PLoS ONE 13(6):e0199912 "
        "(OpenSim model 'HYOID'; its neck-muscle architecture follows Vasavada 1998)."
    ),
    "thelen2003": (
        "Thelen DG (2003). Adjustment of muscle mechanics model parameters to "
        "simulate dynamic contractions in older adults. J Biomech Eng 125:70-77 "
        "(activation/deactivation time constants 10/40 ms)."
    ),
    "millard2013": (
        "Millard M, Uchida T, Seth A, Delp SL (2013). Flexing computational muscle: "
        "modeling and simulation of musculotendon dynamics. J Biomech Eng "
        "135:021005 (max eccentric force multiplier 1.4, vmax 10 L_opt/s)."
    ),
    "wolff": (
        "Bron AJ, Tripathi RC, Tripathi BJ (1997). Wolff's Anatomy of the Eye and "
        "Orbit, 8th ed. (extraocular muscle belly/tendon lengths, insertion "
        "distances from the limbus - spiral of Tillaux, 23 deg angle of the "
        "vertical recti, ~51-54 deg of the obliques)."
    ),
    "miller_robinson1984": (
        "Miller JM, Robinson DA (1984). A model of the mechanics of binocular "
        "alignment. Comput Biomed Res 17:436-470 (tabulates Volkmann's 1869 "
        "extraocular muscle cross sections)."
    ),
    "robinson1964": (
        "Robinson DA (1964). The mechanics of human saccadic eye movement. "
        "J Physiol 174:245-264 (globe + orbital tissues heavily overdamped, "
        "little affected by globe mass; elastic and viscous coefficients)."
    ),
    "demer2002": (
        "Demer JL (2002). The orbital pulley system: a revolution in concepts of "
        "orbital anatomy. Ann N Y Acad Sci 956:17-32 (rectus pulleys near the "
        "globe equator set the muscles' pulling directions)."
    ),
    "bekerman2014": (
        "Bekerman I, Gottlieb P, Vaiman M (2014). Variations in eyeball diameters "
        "of the healthy adults. J Ophthalmol 2014:503645 (axial diameter ~24 mm)."
    ),
    "dodgson2004": (
        "Dodgson NA (2004). Variation and extrema of human interpupillary distance. "
        "Proc SPIE 5291:36-46 (adult mean ~63-64 mm)."
    ),
    "guitton_volle1987": (
        "Guitton D, Volle M (1987). Gaze control in humans: eye-head coordination "
        "during orienting movements to targets within and beyond the oculomotor "
        "range. J Neurophysiol 58:427-459 (oculomotor range about +-45-55 deg)."
    ),
}

# ---------------------------------------------------------------------------
# Cervical joints
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class HingeSpec:
    name: str
    axis: Vec3  # in the parent (= head) frame orientation
    range_deg: tuple[float, float]
    stiffness: float  # N m / rad
    damping: float  # N m s / rad
    armature: float  # kg m^2
    source: str


# Pivot of the lumped head-neck joint: centre of the C7/T1 intervertebral disc,
# read off the MyoFullBody cervical mesh (lowest cervical vertebral body,
# centre of the body, midline), in HEAD-frame coordinates.
CERVICAL_PIVOT_HEAD: Vec3 = (-0.013, -0.100, 0.0)

# Total cervical ranges (skull-C2 + C2-T1) of Vasavada et al. 1998, Table 2:
# flexion-extension 40+82 = 122 deg, lateral bending 13+67 = 80 deg, axial
# rotation 77+55 = 132 deg; each split evenly about neutral as in that table's
# "one-sided" column.  Passive stiffness/damping are calibrated: the lumped
# joint must hold the 2.4 kg head-neck against gravity (toppling moment
# m g h ~ 4 N m/rad about C7/T1) with the muscles relaxed, so k = 20 N m/rad
# in flexion/bending leaves a static sag of ~1-2 deg; damping is near critical
# for the head's ~0.08 kg m^2 moment of inertia about the pivot.
CERVICAL_JOINTS: tuple[HingeSpec, ...] = (
    HingeSpec(
        "neck_flexion", (0.0, 0.0, -1.0), (-61.0, 61.0), 20.0, 2.5, 0.01,
        "range: vasavada1998 Table 2; positive = flexion (chin to chest); "
        "stiffness/damping calibrated",
    ),
    HingeSpec(
        "neck_lateral_bending", (1.0, 0.0, 0.0), (-40.0, 40.0), 20.0, 2.5, 0.01,
        "range: vasavada1998 Table 2; positive = right ear towards right shoulder; "
        "stiffness/damping calibrated",
    ),
    HingeSpec(
        "neck_axial_rotation", (0.0, 1.0, 0.0), (-66.0, 66.0), 10.0, 1.5, 0.01,
        "range: vasavada1998 Table 2; positive = face turns to the LEFT "
        "(right-hand rule about the superior axis); stiffness/damping calibrated",
    ),
)

# ---------------------------------------------------------------------------
# Neck muscles
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Point:
    """An attachment or via point on a generic segment.

    ``segment`` is one of 'torso', 'clavicle', 'scapula', 'neck', 'head'
    (clavicle/scapula get the side suffix).  ``pos`` is in that segment's
    frame for torso/clavicle/scapula and in the HEAD frame for neck/head.
    """

    segment: str
    pos: Vec3


@dataclass(frozen=True)
class MuscleArchitecture:
    f_max: float  # peak isometric force [N]
    l_opt: float  # optimal fibre length [m]
    l_slack: float  # tendon slack length [m]
    pennation_deg: float  # pennation angle at optimal fibre length [deg]


@dataclass(frozen=True)
class NeckMuscle:
    name: str
    architecture: MuscleArchitecture
    path: tuple[Point, ...]  # origin, optional via points, insertion
    source: str


_MORT = "mortensen2018 (after vasavada1998)"

# Architecture: Vasavada et al. 1998 as implemented in the Mortensen et al. 2018
# OpenSim model (element named in brackets).  Paths: origins and insertions
# placed on the MyoFullBody meshes at the anatomical landmarks named in the
# comment (Gray's Anatomy descriptions); they are not copied from the OpenSim
# model, whose segment frames differ from MyoFullBody's.
NECK_MUSCLES: tuple[NeckMuscle, ...] = (
    NeckMuscle(
        "sternocleidomastoid",  # sternal head
        MuscleArchitecture(186.165, 0.108, 0.056123, 15.0),
        (
            Point("torso", (0.038, 0.352, 0.012)),  # anterior manubrium
            Point("head", (-0.008, 0.010, 0.054)),  # lateral mastoid process
        ),
        f"{_MORT} [stern_mast]",
    ),
    NeckMuscle(
        "cleidomastoid",  # clavicular head of sternocleidomastoid
        MuscleArchitecture(93.0825, 0.108, 0.035198, 15.0),
        (
            Point("clavicle", (-0.004, 0.013, 0.035)),  # medial third of clavicle
            Point("head", (-0.008, 0.012, 0.054)),  # mastoid process
        ),
        f"{_MORT} [cleid_mast]",
    ),
    NeckMuscle(
        "splenius_capitis",
        MuscleArchitecture(69.314, 0.095, 0.081861, 0.0),
        (
            Point("torso", (-0.068, 0.372, 0.004)),  # T1-T2 spinous processes
            Point("head", (-0.032, 0.015, 0.050)),  # mastoid / lateral sup. nuchal line
        ),
        f"{_MORT} [splen_cap_sklthx]",
    ),
    NeckMuscle(
        "semispinalis_capitis",
        MuscleArchitecture(89.67, 0.068, 0.06889, 5.0),
        (
            Point("torso", (-0.056, 0.380, 0.026)),  # T1-T3 transverse processes
            Point("neck", (-0.052, -0.060, 0.014)),  # over the C5 laminae
            Point("head", (-0.063, 0.028, 0.012)),  # between the nuchal lines
        ),
        f"{_MORT} [semi_cap_sklthx]",
    ),
    NeckMuscle(
        "upper_trapezius",  # clavicular (descending) part
        MuscleArchitecture(108.64, 0.084, 0.119222, 30.0),
        (
            Point("clavicle", (-0.025, 0.020, 0.095)),  # lateral third of clavicle
            Point("head", (-0.070, 0.036, 0.015)),  # medial superior nuchal line
        ),
        f"{_MORT} [trap_cl]",
    ),
    NeckMuscle(
        "levator_scapulae",
        MuscleArchitecture(106.82, 0.113, 0.021875, 0.0),
        (
            Point("scapula", (-0.085, -0.025, -0.085)),  # superior angle of scapula
            Point("neck", (-0.010, -0.008, 0.034)),  # C1-C2 transverse processes
        ),
        f"{_MORT} [levator_scap]",
    ),
    NeckMuscle(
        "scalenus_anterior",
        MuscleArchitecture(138.915, 0.042, 0.053421, 10.0),
        (
            Point("torso", (-0.005, 0.375, 0.050)),  # scalene tubercle of 1st rib
            Point("neck", (0.002, -0.045, 0.024)),  # C4 anterior tubercle
        ),
        f"{_MORT} [scalenus_ant]",
    ),
    NeckMuscle(
        "scalenus_medius",
        MuscleArchitecture(100.94, 0.050, 0.061508, 10.0),
        (
            Point("torso", (-0.025, 0.385, 0.060)),  # 1st rib behind subclavian groove
            Point("neck", (-0.012, -0.030, 0.026)),  # C3 posterior tubercle
        ),
        f"{_MORT} [scalenus_med]",
    ),
    NeckMuscle(
        "scalenus_posterior",
        MuscleArchitecture(76.93, 0.062, 0.072845, 10.0),
        (
            Point("torso", (-0.035, 0.360, 0.080)),  # outer surface of 2nd rib
            Point("neck", (-0.018, -0.065, 0.027)),  # C5-C6 posterior tubercles
        ),
        f"{_MORT} [scalenus_post]",
    ),
    NeckMuscle(
        "longus_colli",  # vertical + superior oblique part, T2 body to atlas
        MuscleArchitecture(32.319, 0.08913, 0.087519, 5.0),
        (
            Point("torso", (-0.017, 0.372, 0.008)),  # anterior T2 vertebral body
            Point("neck", (0.004, -0.075, 0.008)),  # anterior C6 body
            Point("neck", (0.007, -0.045, 0.006)),  # anterior C4 body
            Point("neck", (0.007, 0.000, 0.004)),  # anterior tubercle of atlas
        ),
        f"{_MORT} [long_col_c1thx]",
    ),
)

# Shared MuJoCo muscle curve parameters for neck muscles.
NECK_MUSCLE_DYNAMICS = (0.010, 0.040)  # activation, deactivation [s]: thelen2003
MUSCLE_VMAX = 10.0  # max shortening velocity [L0/s]: millard2013 / OpenSim default
MUSCLE_FVMAX = 1.4  # eccentric force plateau: millard2013 (as in the source model)
MUSCLE_LMIN, MUSCLE_LMAX = 0.5, 1.6  # MuJoCo default active force-length support
MUSCLE_FPMAX = 1.3  # MuJoCo default passive force at lmax
MUSCLE_OPERATING_RANGE = (0.75, 1.05)  # MuJoCo 'range'; only used to set L0 and LT

# ---------------------------------------------------------------------------
# Eyes
# ---------------------------------------------------------------------------

EYE_RADIUS = 0.012  # globe radius [m]: axial length ~24 mm, bekerman2014
EYE_MASS = 0.0075  # [kg], ~7.5 g (solid sphere of ~1.0 g/cm^3 and radius 12 mm)
EYE_INERTIA = 0.4 * EYE_MASS * EYE_RADIUS**2  # solid sphere
# Globe centre of the RIGHT eye in the head frame, from the MyoFullBody skull
# mesh: centre of the orbital opening (y, z) and ~14 mm of corneal protrusion
# beyond the lateral orbital rim (x); inter-ocular distance 64 mm (dodgson2004).
EYE_CENTER_HEAD: Vec3 = (0.066, 0.055, 0.032)
EYE_WRAP_RADIUS = 0.0115  # wrapping sphere, just inside the insertions (r = 12 mm)
CAMERA_OFFSET = 0.013  # camera 1 mm in front of the corneal apex, on the visual axis
CAMERA_FOVY = 80.0  # [deg]

# Orbital tissue: Robinson (1964) found globe + orbit heavily overdamped with a
# dominant (slow) time constant of ~0.2 s and little influence of globe mass.
# Passive stiffness 0.5 gf/deg at the globe radius = 0.5*9.81e-3 N * 0.012 m
# per deg: the order of magnitude of relaxed-orbit elasticity in robinson1964
# (not a single tabulated value; treat as approximate).
ORBIT_STIFFNESS = 0.5 * 9.81e-3 * EYE_RADIUS * 180.0 / math.pi  # N m/rad
ORBIT_DAMPING = 0.2 * ORBIT_STIFFNESS  # N m s/rad: slow plant time constant 0.2 s
# Numerical armature (~25x the globe's own inertia).  Needed because MuJoCo's
# Euler integrator treats the muscles' force-velocity damping explicitly; with
# the 4e-7 kg m^2 globe alone that loop is unstable at dt = 2 ms.  The plant
# stays overdamped (zeta ~ 1.8) so, as Robinson observed for the real globe,
# the added inertia barely changes the response.
EYE_ARMATURE = 1.0e-5

# Fick gimbal: horizontal about the head's superior axis, then vertical about
# the (rotated) lateral axis, then torsion about the line of sight.
EYE_JOINTS: tuple[HingeSpec, ...] = (
    HingeSpec(
        "eye_horizontal", (0.0, 1.0, 0.0), (-45.0, 45.0), ORBIT_STIFFNESS,
        ORBIT_DAMPING, EYE_ARMATURE,
        "positive = gaze to the subject's LEFT (both eyes); range guitton_volle1987",
    ),
    HingeSpec(
        "eye_vertical", (0.0, 0.0, 1.0), (-45.0, 40.0), ORBIT_STIFFNESS,
        ORBIT_DAMPING, EYE_ARMATURE,
        "positive = elevation; range approximate (guitton_volle1987, up < down)",
    ),
    HingeSpec(
        "eye_torsion", (1.0, 0.0, 0.0), (-15.0, 15.0), ORBIT_STIFFNESS,
        ORBIT_DAMPING, EYE_ARMATURE,
        "positive = upper pole of the globe to the subject's right "
        "(extorsion of the right eye, intorsion of the left); range approximate",
    ),
)


@dataclass(frozen=True)
class Rectus:
    name: str
    csa_mm2: float  # Volkmann (1869) cross section as tabulated in miller_robinson1984
    belly_mm: float  # wolff
    tendon_mm: float  # wolff
    limbus_to_insertion_mm: float  # wolff (spiral of Tillaux)
    direction: str  # 'lateral', 'medial', 'superior', 'inferior'
    origin: tuple[float, float, float]  # (anterior, superior, lateral) mm, globe centre = 0


@dataclass(frozen=True)
class Oblique:
    name: str
    csa_mm2: float
    belly_mm: float
    tendon_mm: float
    origin: tuple[float, float, float]  # (anterior, superior, lateral) mm
    pulley: tuple[float, float, float] | None  # trochlea for the superior oblique
    insertion: tuple[float, float, float]  # on the globe, |p| = 12 mm


LIMBUS_RADIUS_MM = 5.8  # half the horizontal corneal diameter (~11.6 mm), wolff
VERTICAL_RECTI_ANGLE_DEG = 23.0  # angle of SR/IR with the visual axis, wolff
ARC_OF_CONTACT_MM = 6.0  # rectus leaves the globe ~6 mm behind its insertion (assumed)
PULLEY_DISTANCE_MM = 6.0  # pulley ring 6 mm along the muscle from that tangent point
# Annulus of Zinn at the orbital apex ~31 mm behind and ~14 mm medial to the
# globe centre (orbit axis ~23 deg from the visual axis, wolff); each rectus
# arises from its own side of the ring (ring radius ~4 mm).
RECTI: tuple[Rectus, ...] = (
    Rectus("lateral_rectus", 16.73, 40.6, 8.8, 6.9, "lateral", (-31.0, 1.5, -10.0)),
    Rectus("medial_rectus", 17.39, 40.8, 3.7, 5.5, "medial", (-31.0, 1.5, -18.0)),
    Rectus("superior_rectus", 11.34, 41.8, 5.8, 7.7, "superior", (-31.0, 6.0, -14.5)),
    Rectus("inferior_rectus", 15.85, 40.0, 5.5, 6.5, "inferior", (-31.0, -2.5, -14.0)),
)
# Obliques: the superior oblique arises above-medial to the annulus and turns
# in the trochlea (superomedial orbital rim); its reflected tendon runs back
# and laterally (~55 deg to the visual axis) to insert behind the equator on
# the superotemporal globe.  The inferior oblique arises from the anterior
# medial orbital floor and runs back and laterally under the globe to the
# posterior inferotemporal globe near the macula (wolff).
OBLIQUES: tuple[Oblique, ...] = (
    Oblique(
        "superior_oblique", 19.34, 40.0, 26.0,
        origin=(-31.0, 7.0, -17.0), pulley=(8.0, 12.0, -15.5),
        insertion=(-6.4, 8.8, 5.1),
    ),
    Oblique(
        "inferior_oblique", 7.88, 37.0, 1.0,
        origin=(8.0, -13.5, -13.0), pulley=None,
        insertion=(-6.5, -2.5, 9.8),
    ),
)
# The cross sections (LR 16.73, MR 17.39, SR 11.34, IR 15.85, SO 19.34,
# IO 7.88 mm^2) were transcribed from secondary quotations of the Miller &
# Robinson table, not from the 1984 paper itself: check them against it.
# Peak force = cross section x specific tension.  Calibrated: 0.06 N/mm^2 makes
# the lateral rectus peak force ~1 N (~100 gf), the order of the largest
# tensions recorded in human extraocular muscles; the relative strengths of
# the six muscles follow Volkmann's cross sections.
EOM_SPECIFIC_TENSION = 0.06  # N/mm^2
EOM_DYNAMICS = (0.005, 0.010)  # activation, deactivation [s]; fast-twitch, chosen

# ---------------------------------------------------------------------------
# Vestibular organ
# ---------------------------------------------------------------------------
# Midpoint between the two labyrinths: midsagittal plane, at the level of the
# external acoustic meatus (~2 cm below the orbit centres), head frame.
VESTIBULAR_POS_HEAD: Vec3 = (0.005, 0.030, 0.0)

# ---------------------------------------------------------------------------
# Touch
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TouchZone:
    """A touch-sensitive box on one body, as fractions of the body's padded
    collision-geometry bounding box (in an optionally yawed body frame).

    Fractions are ``(lo, hi)`` per axis ``(x, y, z)`` of that frame, for the
    RIGHT side; on the left side the z fractions are mirrored.
    """

    name: str  # region name, sensor is touch_<name>_<side>
    body: str  # body name without side suffix, '{s}' marks where the side goes
    fx: tuple[float, float] = (0.0, 1.0)
    fy: tuple[float, float] = (0.0, 1.0)
    fz: tuple[float, float] = (0.0, 1.0)
    yaw_from: str | None = None  # None: body axes; 'toes': align with the MTP line


TOUCH_PAD = 0.004  # [m] padding around the collision geometry (covers contact points)

_DIGITS = ("index", "middle", "ring", "little")
_RAYS = ("second", "third", "fourth", "fifth")
_FINGER_BODIES = {
    # digit: (distal, middle, proximal, metacarpal)
    "index": ("distph2_{s}", "midph2_{s}", "2proxph_{s}", "secondmc_{s}"),
    "middle": ("distph3_{s}", "midph3_{s}", "3proxph_{s}", "thirdmc_{s}"),
    "ring": ("distph4_{s}", "midph4_{s}", "4proxph_{s}", "fourthmc_{s}"),
    "little": ("distph5_{s}", "midph5_{s}", "5proxph_{s}", "fifthmc_{s}"),
}


def _hand_zones() -> tuple[TouchZone, ...]:
    # Hand segment frames: y points proximally (fingers hang along -y in the
    # reference pose), so fy = (0, 0.5) is the distal half of a segment.
    zones = [
        TouchZone("thumb_distal", "distal_thumb_{s}"),
        TouchZone("thumb_middle", "proximal_thumb_{s}"),  # proximal phalanx
        TouchZone("thumb_proximal", "firstmc_{s}", fy=(0.0, 0.5)),  # 1st MC head
    ]
    for digit in _DIGITS:
        distal, middle, proximal, _ = _FINGER_BODIES[digit]
        zones += [
            TouchZone(f"{digit}_distal", distal),  # fingertip pad
            TouchZone(f"{digit}_middle", middle),
            TouchZone(f"{digit}_proximal", proximal),
        ]
    zones.append(TouchZone("palm_thenar", "firstmc_{s}", fy=(0.5, 1.0)))
    for digit in _DIGITS:
        mc = _FINGER_BODIES[digit][3]
        zones += [
            TouchZone(f"palm_{digit}_distal", mc, fy=(0.0, 0.5)),  # MC head
            TouchZone(f"palm_{digit}_proximal", mc, fy=(0.5, 1.0)),  # MC base
        ]
    return tuple(zones)


def _foot_zones() -> tuple[TouchZone, ...]:
    # calcn frame: x anterior, z lateral (right foot); z fractions below are for
    # the right foot (low z = medial) and get mirrored for the left.
    third = (0.0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1.0)
    heel, midfoot, forefoot = (0.0, 0.3), (0.3, 0.6), (0.6, 1.0)
    zones = [
        TouchZone("heel_medial", "calcn_{s}", fx=heel, fz=(0.0, 0.5)),
        TouchZone("heel_lateral", "calcn_{s}", fx=heel, fz=(0.5, 1.0)),
    ]
    for label, fz in zip(("medial", "central", "lateral"), third):
        zones.append(TouchZone(f"midfoot_{label}", "calcn_{s}", fx=midfoot, fz=fz))
    for label, fz in zip(("medial", "central", "lateral"), third):
        zones.append(TouchZone(f"forefoot_{label}", "calcn_{s}", fx=forefoot, fz=fz))
    # toes body: ball of the foot (posterior capsule, over the MTP joints) and
    # the toes (anterior capsule), in a frame whose x is perpendicular to the
    # oblique MTP line.
    for label, fz in zip(("medial", "central", "lateral"), third):
        zones.append(
            TouchZone(f"ball_{label}", "toes_{s}", fx=(0.0, 0.5), fz=fz, yaw_from="toes")
        )
    quarters = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))
    for label, fz in zip(("hallux", "second", "third", "fourth_fifth"), quarters):
        zones.append(
            TouchZone(f"toe_{label}", "toes_{s}", fx=(0.5, 1.0), fz=fz, yaw_from="toes")
        )
    return tuple(zones)


HAND_TOUCH_ZONES = _hand_zones()  # 24 per hand
FOOT_TOUCH_ZONES = _foot_zones()  # 15 per foot
