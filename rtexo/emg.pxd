# Cython declarations for rtexo/emg.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

cdef class CausalSos:
    cdef public tuple _coef
    cdef public list _z
    @cython.locals(y=double, b0=double, b1=double, b2=double, a1=double, a2=double, i=Py_ssize_t)
    cpdef double step(self, double x)

cdef class EnvelopeFilter:
    cdef readonly CausalSos hp, lp        # readonly: never None in compiled code
    cdef public double last_hp
    @cython.locals(y=double)
    cpdef double step(self, double raw)

cdef class QualityMonitor:
    cdef public object cfg
    cdef public Py_ssize_t n, count, clipped
    cdef public double sum_raw, sum_sq_hp, clip_limit, offset_limit, g1, g2, g_coef, hum_fraction, clip_mV
    cdef public Py_ssize_t status
    @cython.locals(sum_raw=double, limit=double, g1=double, g2=double, clip=double, mains=double, n=Py_ssize_t)
    cpdef Py_ssize_t step(self, double raw, double hp)

cdef class JointTorqueBound:
    cdef public tuple M_e, L_e
    cpdef double bound(self, Py_ssize_t i, double u)

cdef class EmgPipeline:
    cdef public object cfg, bound
    cdef public Py_ssize_t n_joints
    cdef public tuple inv_mvc
    cdef public list envelopes, monitors, e, status, ok, _channels
    @cython.locals(j=Py_ssize_t, i=Py_ssize_t, n=Py_ssize_t, x=double, a_emg=double, st=Py_ssize_t, ej=double, inv=double,
                   k_A=double, x_exp=double, c1=double, c0=double, env=EnvelopeFilter, mon=QualityMonitor)
    cpdef list step(self, object raw, Py_ssize_t lead_off=*)
