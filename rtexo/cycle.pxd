# Cython declarations for rtexo/cycle.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython

cdef class Cycle:
    cdef public object cfg, controller, drives, amplifiers, amplifier, devices, supervisor, chain, muscle_names, emg
    cdef public object _emg_order, tau_e, _zero, _emg_e, _emg_status, master, routes, own_ids
    cdef public object state_fields, truth_fields, _stale_k, _chain_k, _sample, _tau_e_held
    cdef public double dt
    cdef public Py_ssize_t n, emg_stale_cycles, _emg_bit, k, gap, frames_in, frames_unknown, stale_inputs, stale_late
    cdef dict __dict__                   # attributes a test adds
    cpdef receive(self, object can_id, object data)
    cpdef bint complete(self, Py_ssize_t k)
    @cython.locals(gap=Py_ssize_t, stale=Py_ssize_t, bit=Py_ssize_t, state=Py_ssize_t, n_run=Py_ssize_t, t=double, dt=double,
                   x=double)
    cpdef list update(self, Py_ssize_t k)
