"""qreg3d: robust 3D point cloud registration from single quadric correspondences (Q-REG).

>>> import qreg3d
>>> res = qreg3d.register(source, target, correspondences)   # doctest: +SKIP
>>> res.transformation                                        # (4, 4), source -> target
>>> res = qreg3d.register_clouds(source_scan, target_scan, voxel_size=0.05)   # doctest: +SKIP
>>> many = qreg3d.register_many([scan0, scan1, scan2], voxel_size=0.05)     # doctest: +SKIP
"""
from . import features  # qreg3d.features.match_clouds: the raw-scan front end of register_clouds
from .api import RegistrationResult, register, register_clouds
from .estimators import methods
from .multiway import register_many

__version__ = "0.1.0"
__all__ = ["RegistrationResult", "features", "register", "register_clouds", "register_many", "methods", "__version__"]
