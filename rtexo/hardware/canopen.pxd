# Cython declarations for rtexo/hardware/canopen.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython

cdef class Tpdo:
    cdef public object cob_id, codec, keys, start_counter, rx_k, name, data
    cdef public Py_ssize_t every, phase
    cdef public bint started
    cpdef bint due(self, Py_ssize_t k)
    cpdef on_sync(self, Py_ssize_t k, object counter, Py_ssize_t skipped)
    cpdef received(self, Py_ssize_t k)

cdef class CanopenInterface:
    cdef public object name, node_id, label, settings, sync_overflow, tpdos, _every_sync, rpdos
    cdef public object hb_seen, hb_state, last_fresh, late_k, _sync_k, _sparse, on_fault
    cdef dict __dict__                   # attributes a subclass or a test adds
    cdef public double dt
    cdef public Py_ssize_t hb_rx, frames_bad, frames_late, emcy_count, _k
    cdef public bint fresh, _open, booted
    @cython.locals(t=Tpdo)
    cpdef complete(self, Py_ssize_t k)
    @cython.locals(t=Tpdo)
    cpdef read(self, Py_ssize_t k)
