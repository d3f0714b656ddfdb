# Cython declarations for rtexo/fieldbus/pdo.py (setup.py: the compiled hot path; the code is the .py's)
cimport cython

cdef class PdoCodec:
    cdef public object entries, struct, pack, _unpack
    cdef public Py_ssize_t size
    cpdef object unpack(self, object data)
