# Cython declarations for rtexo/model.py (setup.py: the compiled hot path; the math is the .py's)
cimport cython

@cython.locals(c2=double, h12=double)
cpdef tuple H(object theta, double q2)
@cython.locals(h=double)
cpdef tuple C(object theta, double q2, double dq1, double dq2)
@cython.locals(s12=double)
cpdef tuple g(object theta, double q1, double q2)
@cython.locals(t1=double, t2=double, t3=double, t4=double, t5=double, t6=double, t7=double, c2=double, s2=double,
               s12=double, h12=double, h=double, y1=double, y2=double)
cpdef tuple Y_theta(object theta, double q1, double q2, double v1, double v2, double a1, double a2)
@cython.locals(t1=double, t2=double, t3=double, t4=double, t5=double, t6=double, t7=double, c2=double, s2=double,
               s12=double, h11=double, h12=double, h=double, b1=double, b2=double, det=double)
cpdef tuple forward_dynamics(object theta, double q1, double q2, double dq1, double dq2, double tau1, double tau2)
