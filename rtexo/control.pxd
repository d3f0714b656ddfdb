# Cython declarations for rtexo/control.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython
from rtexo.impedance cimport ImpedanceFilter

cdef class ControlChain:
    cdef public Py_ssize_t n
    cdef public double dt
    cdef public object model, law, trajectory, T, _frozen, _zero
    cdef readonly ImpedanceFilter impedance   # readonly: never None in compiled code
    cdef dict __dict__                   # attributes a test adds
    @cython.locals(imp=ImpedanceFilter, i=Py_ssize_t)
    cpdef object reference(self, double t, object hold_from, object tau_e)
    cpdef object update(self, object q, object dq, object ref, object tau_e, double period)
    cpdef advance(self, object tau_e, double period)
    @cython.locals(x=double, T=double)
    cpdef list clamp(self, object u)
