# Cython declarations for rtexo/impedance.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

cdef class ImpedanceFilter:
    cdef public tuple h, d, k
    cdef public double dt
    cdef public list _coef, qe, dqe
    cdef public dict _cache
    cpdef list _coefficients(self, double period)
    cpdef double accel(self, Py_ssize_t i, double tau_e)
    @cython.locals(q=double, v=double, t=double, a00=double, a01=double, b0=double, a10=double, a11=double, b1=double,
                   i=Py_ssize_t)
    cpdef advance(self, object tau_e, double period)
