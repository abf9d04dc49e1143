"""apsojax: markerless multi-view articulated pose tracking with (adaptive hierarchical) PSO, in JAX.

Implements Ivekovic, John & Trucco (2010), "Markerless multi-view articulated pose estimation using adaptive
hierarchical PSO": a 31-DOF truncated-cone body (§4.1), the Balan et al. edge + silhouette fitness (§4.3),
inertia-weight PSO (§3), the 12-step hierarchy HPSO (§5) and the adaptive APSO (§6); an annealed particle filter
baseline (`apf`).
"""

from . import (
    adaptive,
    apf,
    body,
    cameras,
    capture,
    distributed,
    driver,
    export,
    fitness,
    hierarchy,
    ik,
    initialise,
    mocap,
    observe,
    pso,
    render,
    results,
    sequence,
    track,
)
from .adaptive import Thresholds, default_thresholds, derive_thresholds
from .apf import apf_frame
from .body import DOF_NAMES, JOINT_NAMES, SEGMENT_NAMES, Body, BodyDims, joint_positions, pose_from_dict, pose_to_dict
from .cameras import CalibrationError, Cameras, load_calibration, project
from .driver import Tracker
from .export import read_trc, write_bvh, write_csv, write_trc
from .fitness import FitnessConfig, Observations, make_model, quality, swarm_fitness, terms
from .hierarchy import TABLE2, Hierarchy, Step, flat_hierarchy, hpso_hierarchy
from .ik import fit_pose, fit_sequence
from .initialise import InitConfig, Initialisation, initialise, visual_hull  # noqa: F811 (aj.initialise: the function)
from .mocap import BVHError, joints15, load_bvh, load_clip
from .observe import LostViewWarning, ObserveConfig, device_observations, observe  # noqa: F811 (aj.observe is the function)
from .pso import PSO, RESULTS, PSOMinimiser, PSOParams, minimise, minimise_box
from .results import TrackResult, mean_joint_error
from .sequence import Sequence, SequenceError, load_sequence, write_sequence
from .track import FrameRecord, Problem, TrackerConfig, TrackerParams, track_frame

EXAMPLE = __import__("pathlib").Path(__file__).parent / "data" / "example_walk"
"""The bundled example sequence (real CMU walk 02_01, rendered in 4 views; see data/example_walk/README.md)."""

__version__ = "0.1.0"
