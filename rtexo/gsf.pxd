# Cython declarations for rtexo/gsf.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

cpdef double sat(double x)
cpdef double actuator(double u, double T)
cpdef double sigma_h(double x, double M)
@cython.locals(y=double)
cpdef double sigma_s(double x, double L, double M)
@cython.locals(a=double, c=double)
cpdef double sigma_s_prime(double x, double L, double M)
