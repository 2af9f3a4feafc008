"""nodempc: learned-dynamics model predictive control on Gymnasium's Acrobot-v1.

Importing nodempc pins the CPU kernels (``nodempc.kernels``) before torch computes anything, so that the
same params train the same weights on every x86-64 CPU with AVX2.
"""

from nodempc import kernels as _kernels

_kernels.pin()
