# Cython declarations for sim_plant/arm.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

cdef class Arm:
    cdef public object model, q, dq, _accel
    cdef public Py_ssize_t n, substeps
    @cython.locals(h=double, vi=double, ai=double, bi=double, ci=double, di=double, qi=double, wi=double, xi=double,
                   yi=double)
    cpdef advance(self, object tau, double dt, object locked=*)
