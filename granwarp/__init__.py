"""granwarp: flow and fracture of granular materials with bonded tetrahedral blocks on NVIDIA Warp.

Grains are meshed into tetrahedral rigid blocks glued by breakable Timoshenko beams (Liu et al. 2019);
blocks touch walls and each other through the common plane. The same Warp kernels run on the CPU
and on CUDA GPUs. Units are SI throughout.

Importing granwarp turns Warp's init banner and module-load lines off (warnings stay); set
``GRANWARP_WARP_VERBOSE=1`` in the environment, or ``warp.config.log_level = warp.LOG_INFO`` after the
import, to see them (:mod:`granwarp.warp_config`).
"""

from .version import __version__
from .warp_config import default_messages

default_messages()  # first: Warp's banner and module-load lines off (granwarp.warp_config)

# ruff: noqa: E402
from .builder import Material, ModelBuilder
from .cluster import run_cluster
from .config import load_config
from .contact import common_plane, plane_contact
from .contacts import Contacts
from .ensemble import Ensemble, EnsembleResult, resume_ensemble
from .errors import ConfigError, GranwarpError, MeshError
from .fragments import find_fragments, sieve
from .mesh import TetMesh, instance_grains, load_mesh, mesh_sphere, random_quaternions
from .model import Control, Model, State
from .output import read_history
from .scene import Scene, build_scene
from .simulation import RunResult, Simulation, resume_simulation
from .solver import Solver
from .worlds import world_model, world_state

__all__ = [
    "__version__",
    "build_scene",
    "ConfigError",
    "Contacts",
    "Control",
    "Ensemble",
    "run_cluster",
    "EnsembleResult",
    "GranwarpError",
    "Material",
    "MeshError",
    "Model",
    "ModelBuilder",
    "RunResult",
    "Scene",
    "Simulation",
    "Solver",
    "State",
    "TetMesh",
    "common_plane",
    "find_fragments",
    "instance_grains",
    "load_config",
    "load_mesh",
    "mesh_sphere",
    "plane_contact",
    "random_quaternions",
    "resume_ensemble",
    "resume_simulation",
    "read_history",
    "sieve",
    "world_model",
    "world_state",
]
