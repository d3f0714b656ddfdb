# Cython declarations for rtexo/hardware/cia402.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython
from rtexo.hardware.canopen cimport CanopenInterface, Tpdo

cdef class Interface(CanopenInterface):
    cdef public object joint, drive_state, rad_per_increment, rad_s_per_velocity_unit, nm_per_permille, _fresh_k
    cdef public object _rpdo, _position, _velocity, _statusword
    cdef public double T, max_step, max_dv, position, velocity, _inv_q
    cdef public Py_ssize_t _raw_max
    @cython.locals(t=Tpdo, i=Py_ssize_t)
    cpdef read(self, Py_ssize_t k)
    @cython.locals(m=Py_ssize_t, i_cw=Py_ssize_t, i_tq=Py_ssize_t)
    cpdef tuple write(self, Py_ssize_t k, Py_ssize_t command, double torque)
