# Cython declarations for rtexo/hardware/emg_amplifier.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython
from rtexo.hardware.canopen cimport CanopenInterface

cdef class Interface(CanopenInterface):
    cdef public object channels, _keys, _channels, _status
    cdef public double scale
    cdef public Py_ssize_t lead_off
    cpdef read(self, Py_ssize_t k)
    cpdef list samples(self)
