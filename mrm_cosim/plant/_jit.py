"""Numba options shared by the plant kernels.

``FAST`` allows contraction and reassociation but keeps NaN and infinity semantics
(``nnan``/``ninf`` would let LLVM delete the divergence checks).
"""

FAST = {"contract", "arcp", "reassoc", "nsz", "afn"}

#: Options of the kernels that run inside the integration loop. Without the NRT, numba emits no
#: reference counting for their array arguments: ``NRT_incref``/``NRT_decref`` (atomic
#: operations at every call of the right-hand side) were 38 % of the plant's time under
#: ``perf``. Such kernels may not allocate arrays; their callers pass the work space.
HOT = {"cache": True, "fastmath": FAST, "_nrt": False}
