"""numba options of the hot path (everything called inside the RK4 loop).

``_nrt=False`` switches off numba's reference counting. The hot path never
allocates (all scratch is preallocated by the caller), and with reference
counting on, every array handed from one compiled function to another paid two
atomic operations: half the cost of a closed-loop RK4 step went there (21.5 ->
10.2 µs per step on the 2-link rig, measured). ``error_model="numpy"`` drops the
division-by-zero exception paths (a zero divisor gives inf/nan, which the
divergence check catches). ``nogil`` lets a runner thread integrate while the
server thread serves.
"""
HOT = dict(cache=True, nogil=True, error_model="numpy", _nrt=False)
