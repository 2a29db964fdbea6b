"""Numba options shared by the plant kernels.

``FAST`` allows contraction and reassociation but keeps NaN and infinity semantics
(``nnan``/``ninf`` would let LLVM delete the divergence checks).
"""

FAST = {"contract", "arcp", "reassoc", "nsz", "afn"}
