# Cython declarations for rtexo/controllers/jsic.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

cdef class Law:
    cdef public Py_ssize_t n
    cdef public object inverse_dynamics
    cdef public tuple gains
    @cython.locals(K_P=double, K_D=double, L_P=double, M_P=double, M_D=double, x=double, dx=double, yi=double,
                   te=double, i=Py_ssize_t)
    cpdef tuple update(self, object q, object dq, object ref, object tau_e, object period)
