"""mocap: optical motion-capture processing, from camera data to an animated skeleton in BVH.

Inside the library lengths are in metres and the world is Z-up; file formats convert at the edges
(``mocap.io``). Heavy modules (jax, scipy, OpenCV) are imported lazily by the functions that need them.
"""

from mocap._version import __version__

__all__ = ["__version__"]
