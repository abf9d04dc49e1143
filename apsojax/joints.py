"""The 15 joints of the HumanEva error measure (Sigal, Balan & Black 2010), in the order of DATASET.md: the one
definition, shared by the body model, the BVH reader and the sequence folder (NumPy-free, JAX-free)."""

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "thorax",
    "head",
    "lshoulder",
    "lelbow",
    "lwrist",
    "rshoulder",
    "relbow",
    "rwrist",
    "lhip",
    "lknee",
    "lankle",
    "rhip",
    "rknee",
    "rankle",
)
"""``pelvis`` is the hip-joint midpoint, ``thorax`` the base of the neck, ``head`` the centre of the head; the limb
joints are joint centres."""
