/* The compiled forms of the cmgsim slaves' per-step kernels (linux64), loaded by fmus/kernels.py.
 *
 * Each function below performs the operations of the Python kernel it names, in the same order and
 * with the same libm functions (cos, sin, exp, pow, atan2, sqrt), so that compiled with
 * -ffp-contract=off (no fused multiply-add, orchestrator/build.py) it gives the same doubles, bit for
 * bit, as the Python form (tests/fmus/test_kernels.py runs both on the shipped scenarios).  Where the
 * Python sums with sum(), py_sum adds as the loading CPython's sum() does.  A square is x * x on both
 * sides: a C compiler makes pow(x, 2.0) x * x, which Python's x ** 2 (libm's pow) misses by an ulp for
 * about one x in a thousand.  The Python kernels stay the one readable source of the physics;
 * the comments name them, and their docstrings the equations.
 *
 * Each slave has two entry points, given its context alone (one pointer: ctypes converts nothing
 * else), which begins with the call's time t and step dt: <slave>_outputs, its compute_outputs at t,
 * and <slave>_step, the whole of its do_step from t (advance, the check that the state stayed finite,
 * then the outputs at t + dt).  Each returns OK once it has written its results, or DECLINED having
 * written nothing (except t, and the SteeringLaw's DSEA memory advanced as its Python step advances it
 * again): the slave's base (fmus/base.py) then runs the Python hooks, which raise the error with its
 * message (a non-finite input or state, a singular matrix, an overflow) or take a path not compiled here:
 * failed gimbals, a commanded target, and the paths that still use numpy's LAPACK, which the default
 * configuration does not reach: law 3 on more than four gimbals (an SVD basis of the null space) or where
 * its J_e needs the least-squares solution (lstsq), and the pseudoinverse solution where J J^T is exactly
 * singular (lstsq: laws 0, 3 on three gimbals, 4 and 5; law 5's projector then takes pinv).  So a compiled
 * step never differs from a Python one in what it reports.  (One LAPACK result is an input here: the
 * Spacecraft's I^-1, numpy's inv once per configuration, exact for a diagonal I such as the default.)  The constants the Python names (linalg.JACOBI_TOL,
 * steering.JE_COND_MAX, ...) are #defines here, which tests/fmus/test_kernels.py holds to them.
 */
#include <math.h>
#include <stddef.h>

#define OK 0
#define DECLINED 1
#define MAX_GIMBALS 16
#define PREDICTION_STEPS_MAX 20000      /* steering.PREDICTION_STEPS_MAX */
#define PREDICTION_COMMITS_MAX 64       /* steering.PREDICTION_COMMITS_MAX */

/* ------------------------------------------------------------------ cmgphysics.linalg */

/* sum() of floats as the CPython that loads the kernels adds them (fmus/kernels.py sets it): in order
 * before 3.12, with Neumaier's compensation from 3.12 on */
static int compensated_sum = 0;

void cmgsim_kernels_set_summation(int compensated)
{
    compensated_sum = compensated;
}

/* sum(x[0], ..., x[n-1]) as CPython's sum() gives it: the int 0 plus x[0], then each x[i] */
static double py_sum(const double *x, long n)
{
    double s = 0.0, c = 0.0;
    if (n == 0)
        return 0.0;
    s = 0.0 + x[0];
    for (long i = 1; i < n; i++) {
        if (compensated_sum) {
            double t = s + x[i];
            if (fabs(s) >= fabs(x[i]))
                c += (s - t) + x[i];
            else
                c += (x[i] - t) + s;
            s = t;
        } else {
            s += x[i];
        }
    }
    if (c != 0.0 && isfinite(c))
        s += c;
    return s;
}

/* sum(map(mul, x, y)) over n elements, x and y with strides */
static double py_dot(const double *x, long sx, const double *y, long sy, long n)
{
    double p[3 * MAX_GIMBALS];
    for (long i = 0; i < n; i++)
        p[i] = x[i * sx] * y[i * sy];
    return py_sum(p, n);
}

/* every element is finite */
static int finite(const double *x, long n)
{
    for (long i = 0; i < n; i++)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

/* linalg.norm: sqrt of the sum of squares scaled by the largest |x_i|, so that no square overflows
 * or underflows; inf if an element is infinite, else NaN if one is NaN */
static double norm(const double *x, long n)
{
    double big = 0.0, s = 0.0;
    int nan = 0;
    for (long i = 0; i < n; i++) {
        double a = fabs(x[i]);
        if (a > big)
            big = a;
        else if (a != a)
            nan = 1;
    }
    if (big == INFINITY)
        return INFINITY;
    if (nan)
        return NAN;
    if (big == 0.0)
        return 0.0;
    for (long i = 0; i < n; i++) {
        double r = x[i] / big;
        s += r * r;
    }
    return big * sqrt(s);
}

/* linalg.det of a 3 x 3 matrix, row-major */
static double det3(const double *M)
{
    double a = M[0], b = M[1], c = M[2], d = M[3], e = M[4], f = M[5], g = M[6], h = M[7], i = M[8];
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
}

/* linalg.adjugate of a 3 x 3 matrix, row-major */
static void adjugate3(const double *M, double *adj)
{
    double a = M[0], b = M[1], c = M[2], d = M[3], e = M[4], f = M[5], g = M[6], h = M[7], i = M[8];
    double out[9] = {e * i - f * h, c * h - b * i, b * f - c * e,
                     f * g - d * i, a * i - c * g, c * d - a * f,
                     d * h - e * g, b * g - a * h, a * e - b * d};
    for (int k = 0; k < 9; k++)
        adj[k] = out[k];
}

/* linalg.solve of a 3 x 3 system by the adjugate; DECLINED where the Python raises LinAlgError */
static int solve3(const double *M, const double *b, double *x)
{
    double D = det3(M), adj[9];
    if (D == 0.0 || !isfinite(D))
        return DECLINED;
    adjugate3(M, adj);
    for (int r = 0; r < 3; r++)
        x[r] = py_dot(adj + 3 * r, 1, b, 1, 3) / D;
    return OK;
}

/* linalg.matvec, J 3 x n row-major */
static void matvec(const double *J, long n, const double *x, double *out)
{
    for (int r = 0; r < 3; r++)
        out[r] = py_dot(J + r * n, 1, x, 1, n);
}

/* linalg.tmatvec: J^T y */
static void tmatvec(const double *J, long n, const double *y, double *out)
{
    for (long k = 0; k < n; k++)
        out[k] = 0.0;
    for (int r = 0; r < 3; r++)
        for (long k = 0; k < n; k++)
            out[k] += J[r * n + k] * y[r];
}

/* linalg.gram of 3 rows: J J^T, row-major */
static void gram(const double *J, long n, double *M)
{
    const double *r0 = J, *r1 = J + n, *r2 = J + 2 * n;
    M[0] = py_dot(r0, 1, r0, 1, n);
    M[1] = M[3] = py_dot(r0, 1, r1, 1, n);
    M[2] = M[6] = py_dot(r0, 1, r2, 1, n);
    M[4] = py_dot(r1, 1, r1, 1, n);
    M[5] = M[7] = py_dot(r1, 1, r2, 1, n);
    M[8] = py_dot(r2, 1, r2, 1, n);
}

/* linalg.null_vector of a 3 x 4 matrix: the generalized cross product */
static void null_vector4(const double *J, double *N)
{
    double a0 = J[0], a1 = J[1], a2 = J[2], a3 = J[3];
    double b0 = J[4], b1 = J[5], b2 = J[6], b3 = J[7];
    double c0 = J[8], c1 = J[9], c2 = J[10], c3 = J[11];
    double m01 = b0 * c1 - b1 * c0, m02 = b0 * c2 - b2 * c0, m03 = b0 * c3 - b3 * c0;
    double m12 = b1 * c2 - b2 * c1, m13 = b1 * c3 - b3 * c1, m23 = b2 * c3 - b3 * c2;
    N[0] = a1 * m23 - a2 * m13 + a3 * m12;
    N[1] = -(a0 * m23 - a2 * m03 + a3 * m02);
    N[2] = a0 * m13 - a1 * m03 + a3 * m01;
    N[3] = -(a0 * m12 - a1 * m02 + a2 * m01);
}

/* linalg.solve_det of an n x n system (n <= 4), row-major: det(A) and x by Gaussian elimination with
 * partial pivoting; DECLINED (det 0.0, x not written) where a pivot is exactly zero */
static int solve_det(const double *A, long n, const double *b, double *det_out, double *x)
{
    double U[16], y[4], det = 1.0;
    for (long i = 0; i < n * n; i++)
        U[i] = A[i];
    for (long i = 0; i < n; i++)
        y[i] = b[i];
    for (long k = 0; k < n; k++) {
        long p = k;
        double big = fabs(U[k * n + k]);
        for (long i = k + 1; i < n; i++)
            if (fabs(U[i * n + k]) > big) {
                p = i;
                big = fabs(U[i * n + k]);
            }
        if (big == 0.0) {
            *det_out = 0.0;
            return DECLINED;
        }
        if (p != k) {
            for (long j = 0; j < n; j++) {
                double tmp = U[k * n + j];
                U[k * n + j] = U[p * n + j];
                U[p * n + j] = tmp;
            }
            double tmp = y[k];
            y[k] = y[p];
            y[p] = tmp;
            det = -det;
        }
        double pivot = U[k * n + k];
        det = det * pivot;
        for (long i = k + 1; i < n; i++) {
            double f = U[i * n + k] / pivot;
            for (long j = k + 1; j < n; j++)
                U[i * n + j] = U[i * n + j] - f * U[k * n + j];
            y[i] = y[i] - f * y[k];
        }
    }
    for (long i = n - 1; i >= 0; i--) {
        double s = y[i];
        for (long j = i + 1; j < n; j++)
            s = s - U[i * n + j] * x[j];
        x[i] = s / U[i * n + i];
    }
    *det_out = det;
    return OK;
}

/* linalg.jacobi_rotation: t, c and s of the rotation that makes [[alpha, gamma], [gamma, beta]] diagonal */
static void jacobi_rotation(double alpha, double beta, double gamma, double *t, double *cs, double *sn)
{
    double zeta = (beta - alpha) / (2.0 * gamma);
    if (fabs(zeta) > 1e150)
        *t = 0.5 / zeta;
    else
        *t = copysign(1.0, zeta) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
    *cs = 1.0 / sqrt(1.0 + *t * *t);
    *sn = *cs * *t;
}

/* linalg.singular_values of an m x n matrix (m, n <= 4), row-major, by one-sided Jacobi: the largest
 * (big) and the smallest (small); DECLINED where one is not finite */
#define JACOBI_TOL 1e-15      /* linalg.JACOBI_TOL */
#define JACOBI_SWEEPS 30      /* linalg.JACOBI_SWEEPS */
static int singular_value_range(const double *A, long m, long n, double *big, double *small)
{
    double cols[4][4];
    for (long j = 0; j < n; j++)
        for (long k = 0; k < m; k++)
            cols[j][k] = A[k * n + j];
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (long i = 0; i < n - 1; i++)
            for (long j = i + 1; j < n; j++) {
                double *u = cols[i], *v = cols[j], alpha = 0.0, beta = 0.0, gamma = 0.0, t, cs, sn;
                for (long k = 0; k < m; k++) {
                    alpha = alpha + u[k] * u[k];
                    beta = beta + v[k] * v[k];
                    gamma = gamma + u[k] * v[k];
                }
                if (fabs(gamma) <= JACOBI_TOL * sqrt(alpha * beta))
                    continue;
                rotated = 1;
                jacobi_rotation(alpha, beta, gamma, &t, &cs, &sn);
                for (long k = 0; k < m; k++) {
                    double x = u[k], y = v[k];
                    u[k] = cs * x - sn * y;
                    v[k] = sn * x + cs * y;
                }
            }
        if (!rotated)
            break;
    }
    for (long j = 0; j < n; j++) {
        double acc = 0.0;
        for (long k = 0; k < m; k++)
            acc = acc + cols[j][k] * cols[j][k];
        acc = sqrt(acc);
        if (!isfinite(acc))
            return DECLINED;
        if (j == 0 || acc > *big)
            *big = acc;
        if (j == 0 || acc < *small)
            *small = acc;
    }
    return OK;
}

/* linalg.symmetric_eigen of an m x m symmetric matrix (m <= 3), row-major (its upper triangle read): the
 * eigenvalues d, largest first, and the unit vectors U (U[3 j + k]: component k of the vector of d[j]) by
 * cyclic Jacobi rotations; DECLINED where an eigenvalue is not finite (the Python's sort of a NaN) */
static int symmetric_eigen(const double *A, long m, double *d, double *U)
{
    double a[3][3], V[3][3];
    long order[3];
    for (long i = 0; i < m; i++)
        for (long j = 0; j < m; j++) {
            a[i][j] = i <= j ? A[i * m + j] : A[j * m + i];
            V[i][j] = (double)(i == j);
        }
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        int rotated = 0;
        for (long p = 0; p < m - 1; p++)
            for (long q = p + 1; q < m; q++) {
                double apq = a[p][q], t, cs, sn;
                if (fabs(apq) <= JACOBI_TOL * sqrt(fabs(a[p][p] * a[q][q])))
                    continue;
                rotated = 1;
                jacobi_rotation(a[p][p], a[q][q], apq, &t, &cs, &sn);
                a[p][p] = a[p][p] - t * apq;
                a[q][q] = a[q][q] + t * apq;
                a[p][q] = a[q][p] = 0.0;
                for (long r = 0; r < m; r++)
                    if (r != p && r != q) {
                        double x = a[r][p], y = a[r][q];
                        a[r][p] = a[p][r] = cs * x - sn * y;
                        a[r][q] = a[q][r] = sn * x + cs * y;
                    }
                for (long k = 0; k < m; k++) {
                    double x = V[k][p], y = V[k][q];
                    V[k][p] = cs * x - sn * y;
                    V[k][q] = sn * x + cs * y;
                }
            }
        if (!rotated)
            break;
    }
    for (long j = 0; j < m; j++) {
        if (!isfinite(a[j][j]))
            return DECLINED;
        order[j] = j;
    }
    for (long i = 1; i < m; i++)        /* a stable sort, largest first: Python's sorted by -d */
        for (long j = i; j > 0 && -a[order[j]][order[j]] < -a[order[j - 1]][order[j - 1]]; j--) {
            long tmp = order[j];
            order[j] = order[j - 1];
            order[j - 1] = tmp;
        }
    for (long j = 0; j < m; j++) {
        d[j] = a[order[j]][order[j]];
        for (long k = 0; k < m; k++)
            U[3 * j + k] = V[k][order[j]];
    }
    return OK;
}

/* ------------------------------------------------------------------ cmgphysics.kinematics */

/* RotorArray.momentum_jacobian of a three-dimensional array: h (3) and J (3 x n, row-major); unit i
 * has wheel momentum w[i], spin axis a[3 i ..] and transverse axis b[3 i ..] at sigma = 0 */
static void momentum_jacobian(long n, const double *w, const double *a, const double *b,
                              const double *sigma, double *h, double *J)
{
    double h0 = 0.0, h1 = 0.0, h2 = 0.0;
    for (long i = 0; i < n; i++) {
        const double *ai = a + 3 * i, *bi = b + 3 * i;
        double c = w[i] * cos(sigma[i]), sn = w[i] * sin(sigma[i]);
        h0 += ai[0] * c + bi[0] * sn;
        h1 += ai[1] * c + bi[1] * sn;
        h2 += ai[2] * c + bi[2] * sn;
        J[i] = bi[0] * c - ai[0] * sn;
        J[n + i] = bi[1] * c - ai[1] * sn;
        J[2 * n + i] = bi[2] * c - ai[2] * sn;
    }
    h[0] = h0; h[1] = h1; h[2] = h2;
}

/* measures.gradients_of_m of a three-dimensional array: grad m (n) given J(sigma) and M = J J^T */
static void gradient_of_m(long n, const double *w, const double *a, const double *b, const double *sigma,
                          const double *J, const double *M, double *grad_m)
{
    double adj[9], d = det3(M), r;
    adjugate3(M, adj);
    if (0.0 > d)
        d = 0.0;
    r = sqrt(d);
    if (1e-12 > r)
        r = 1e-12;
    double scale = 2.0 * r;
    for (long i = 0; i < n; i++) {
        const double *ai = a + 3 * i, *bi = b + 3 * i;
        double c = w[i] * cos(sigma[i]), sn = w[i] * sin(sigma[i]), ci[3], ji[3], v[3];
        for (int k = 0; k < 3; k++) {
            ci[k] = -(ai[k] * c + bi[k] * sn);
            ji[k] = J[k * n + i];
        }
        for (int k = 0; k < 3; k++)
            v[k] = py_dot(adj + 3 * k, 1, ji, 1, 3);
        grad_m[i] = 2.0 * py_dot(ci, 1, v, 1, 3) / scale;
    }
}

/* ------------------------------------------------------------------ CmgArray (fmus/cmg_array) */

typedef struct {
    double t, dt;                       /* the call's time and step (every context begins with them) */
    long n;
    double rate_max, bandwidth;
    const double *w, *a, *b;            /* the array: w (n), a and b (3 n, unit by unit) */
    const double *rate_cmd;             /* inputs */
    const unsigned char *failed;
    double *angle, *rate, *h, *torque;  /* outputs; angle and rate are the state */
} ArrayCtx;

/* CmgArray._commanded: each command clipped to +-rate_max, 0 for a failed gimbal */
static void commanded(const ArrayCtx *c, double *out)
{
    double lim = c->rate_max;
    for (long i = 0; i < c->n; i++) {
        double x = c->rate_cmd[i];
        if (-lim > x)
            x = -lim;               /* max(x, -lim) */
        if (lim < x)
            x = lim;                /* min(x, lim) */
        out[i] = c->failed[i] ? 0.0 : x;
    }
}

/* CmgArray.compute_outputs */
int cmg_array_outputs(ArrayCtx *c)
{
    long n = c->n;
    double rate[MAX_GIMBALS], h[3], J[3 * MAX_GIMBALS], torque[3];
    if (n > MAX_GIMBALS || !finite(c->rate_cmd, n))
        return DECLINED;
    if (c->bandwidth == 0.0)
        commanded(c, rate);
    else
        for (long i = 0; i < n; i++)
            rate[i] = c->failed[i] ? 0.0 : c->rate[i];
    momentum_jacobian(n, c->w, c->a, c->b, c->angle, h, J);
    matvec(J, n, rate, torque);
    for (long i = 0; i < n; i++)
        c->rate[i] = rate[i];
    for (int r = 0; r < 3; r++) {
        c->h[r] = h[r];
        c->torque[r] = torque[r];
    }
    return OK;
}

/* CmgArray.advance, then CmgSlave._step's check that the state stayed finite */
static int cmg_array_advance(ArrayCtx *c, double dt)
{
    long n = c->n;
    double cmd[MAX_GIMBALS], angle[MAX_GIMBALS], rate[MAX_GIMBALS];
    if (n > MAX_GIMBALS)
        return DECLINED;
    commanded(c, cmd);
    if (c->bandwidth == 0.0) {
        for (long i = 0; i < n; i++) {
            angle[i] = c->angle[i] + cmd[i] * dt;
            rate[i] = cmd[i];
        }
    } else {
        double b = c->bandwidth, decay = exp(-b * dt);
        for (long i = 0; i < n; i++) {
            double r0 = c->failed[i] ? 0.0 : c->rate[i];
            angle[i] = c->angle[i] + (cmd[i] * dt + (r0 - cmd[i]) * (1.0 - decay) / b);
            rate[i] = cmd[i] + (r0 - cmd[i]) * decay;
        }
    }
    for (long i = 0; i < n; i++)
        if (!isfinite(angle[i]) || !isfinite(rate[i]))
            return DECLINED;
    for (long i = 0; i < n; i++) {
        c->angle[i] = angle[i];
        c->rate[i] = rate[i];
    }
    return OK;
}

/* CmgSlave.do_step of the CmgArray from t to t + dt: advance, then the outputs at t + dt */
int cmg_array_step(ArrayCtx *c)
{
    if (c->n > MAX_GIMBALS || !finite(c->rate_cmd, c->n) || cmg_array_advance(c, c->dt) != OK)
        return DECLINED;
    c->t = c->t + c->dt;
    return cmg_array_outputs(c);
}

/* ------------------------------------------------------------------ Spacecraft (fmus/spacecraft) */

typedef struct {
    double t, dt;
    const double *inertia, *inertia_inv;    /* 3 x 3, row-major */
    const double *K;                        /* rate gains (3) */
    double k;                               /* attitude gain */
    const double *q_target, *omega0;        /* normalized target (4), initial rate (3) */
    const double *h_cmg, *torque_cmg, *torque_ext, *q_target_cmd, *omega_target;    /* inputs */
    double max_substep;                     /* largest internal RK4 step, s */
    double *H;                              /* total momentum, body axes (3): the state with q */
    long started;                           /* H holds the momentum (initialization has ended) */
    double *q, *omega, *torque_cmd, *V, *att_error, *impulse;   /* outputs */
} SpacecraftCtx;

/* spacecraft.beta_dot, eq. 6.1 */
static void beta_dot(double b0, double b1, double b2, double b3, double w0, double w1, double w2,
                     double *out)
{
    out[0] = 0.5 * (-b1 * w0 - b2 * w1 - b3 * w2);
    out[1] = 0.5 * (b0 * w0 - b3 * w1 + b2 * w2);
    out[2] = 0.5 * (b3 * w0 + b0 * w1 - b1 * w2);
    out[3] = 0.5 * (-b2 * w0 + b1 * w1 + b0 * w2);
}

/* Spacecraft.compute_outputs for a fixed target (the parameter q_target): spacecraft.tracking_error,
 * control_torque, lyapunov and principal_angle */
/* spacecraft.error_quaternion (quat_multiply((t0, -t1, -t2, -t3), q)) and control_torque with a
 * diagonal K, eq. 6.5: the error quaternion qe and the request tau at attitude q and rate w */
static void lyapunov_law(const double *target, const double *q, const double *w, double k, const double *K,
                         double *qe, double *tau)
{
    double p0 = target[0], p1 = -target[1], p2 = -target[2], p3 = -target[3];
    double q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    qe[0] = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3;
    qe[1] = p0 * q1 + q0 * p1 + p2 * q3 - p3 * q2;
    qe[2] = p0 * q2 + q0 * p2 + p3 * q1 - p1 * q3;
    qe[3] = p0 * q3 + q0 * p3 + p1 * q2 - p2 * q1;
    for (int i = 0; i < 3; i++)
        tau[i] = k * qe[i + 1] + K[i] * w[i];
}

/* spacecraft.lyapunov (eq. 6.4) and principal_angle of the error quaternion qe at rate w */
static void lyapunov_and_angle(const double *inertia, double k, const double *qe, const double *w, double *V,
                               double *angle)
{
    double Iw[3], e0 = qe[0] - 1.0;
    for (int r = 0; r < 3; r++)
        Iw[r] = py_dot(inertia + 3 * r, 1, w, 1, 3);
    *V = k * (e0 * e0 + qe[1] * qe[1] + qe[2] * qe[2] + qe[3] * qe[3]) + 0.5 * py_dot(w, 1, Iw, 1, 3);
    *angle = 2.0 * atan2(norm(qe + 1, 3), fabs(qe[0]));
}

/* the inputs are finite (CmgSlave.check_inputs) */
static int spacecraft_inputs_finite(const SpacecraftCtx *c)
{
    return finite(c->h_cmg, 3) && finite(c->torque_cmg, 3) && finite(c->torque_ext, 3) &&
           finite(c->q_target_cmd, 4) && finite(c->omega_target, 3);
}

static int commanded_target(const SpacecraftCtx *c)
{
    for (int i = 0; i < 4; i++)
        if (c->q_target_cmd[i] != 0.0)
            return 1;
    for (int i = 0; i < 3; i++)
        if (c->omega_target[i] != 0.0)
            return 1;
    return 0;
}

int spacecraft_outputs(SpacecraftCtx *c)
{
    double w[3], qe[4], tq[3], V, angle;
    if (!spacecraft_inputs_finite(c) || commanded_target(c))
        return DECLINED;        /* Spacecraft.target: the tracking law, or its refusals */
    if (!c->started) {
        for (int i = 0; i < 3; i++)
            w[i] = c->omega0[i];
    } else {
        double u[3];
        for (int i = 0; i < 3; i++)
            u[i] = c->H[i] - c->h_cmg[i];
        for (int r = 0; r < 3; r++)
            w[r] = py_dot(c->inertia_inv + 3 * r, 1, u, 1, 3);
    }
    lyapunov_law(c->q_target, c->q, w, c->k, c->K, qe, tq);
    lyapunov_and_angle(c->inertia, c->k, qe, w, &V, &angle);
    for (int i = 0; i < 3; i++) {
        c->omega[i] = w[i];
        c->torque_cmd[i] = tq[i];
    }
    *c->V = V;
    *c->att_error = angle;
    return OK;
}

/* spacecraft._renormalized; DECLINED where it raises */
static int renormalized(double *b)
{
    double n = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3]);
    if (!(0.0 < n && n < INFINITY))
        return DECLINED;
    for (int i = 0; i < 4; i++)
        b[i] = b[i] / n;
    return OK;
}

/* the classical RK4 step, as every Python integrator writes it (spacecraft.propagate_momentum,
 * propagate_disturbed and rk4_step): a stage's argument y + c k, then y + (h / 6) (k1 + 2 k2 + 2 k3 + k4),
 * elementwise */
static void rk4_stage(double *out, const double *y, double c, const double *k, long size)
{
    for (long i = 0; i < size; i++)
        out[i] = y[i] + c * k[i];
}

static void rk4_combine(double *y, long size, double h, const double *k1, const double *k2, const double *k3,
                        const double *k4)
{
    for (long i = 0; i < size; i++)
        y[i] = y[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* the right-hand side of spacecraft.propagate_momentum */
static void momentum_rhs(const double *A, const double *g, const double *d, double t, const double *y,
                         double *out)
{
    double u0 = y[4] - g[0] - d[0] * t, u1 = y[5] - g[1] - d[1] * t, u2 = y[6] - g[2] - d[2] * t;
    double w0 = A[0] * u0 + A[1] * u1 + A[2] * u2;
    double w1 = A[3] * u0 + A[4] * u1 + A[5] * u2;
    double w2 = A[6] * u0 + A[7] * u1 + A[8] * u2;
    beta_dot(y[0], y[1], y[2], y[3], w0, w1, w2, out);
    out[4] = -(w1 * y[6] - w2 * y[5]);
    out[5] = -(w2 * y[4] - w0 * y[6]);
    out[6] = -(w0 * y[5] - w1 * y[4]);
}

/* spacecraft.propagate_momentum: y = (beta, H) */
static void propagate_momentum(const double *A, const double *g, const double *d, double dt,
                               long substeps, double *y)
{
    double h = dt / substeps, p[7], q[7], r[7], u[7], s[7];
    for (long k = 0; k < substeps; k++) {
        double t = k * h, c = 0.5 * h;
        momentum_rhs(A, g, d, t, y, p);
        rk4_stage(s, y, c, p, 7);
        momentum_rhs(A, g, d, t + c, s, q);
        rk4_stage(s, y, c, q, 7);
        momentum_rhs(A, g, d, t + c, s, r);
        rk4_stage(s, y, h, r, 7);
        momentum_rhs(A, g, d, t + h, s, u);
        rk4_combine(y, 7, h, p, q, r, u);
    }
}

/* the right-hand side of spacecraft.propagate_disturbed: y = (beta, H, impulse) */
static void disturbed_rhs(const double *A, const double *g, const double *d, const double *e, double t,
                          const double *y, double *out)
{
    double b0 = y[0], b1 = y[1], b2 = y[2], b3 = y[3], H0 = y[4], H1 = y[5], H2 = y[6];
    double u0 = H0 - g[0] - d[0] * t, u1 = H1 - g[1] - d[1] * t, u2 = H2 - g[2] - d[2] * t;
    double w0 = A[0] * u0 + A[1] * u1 + A[2] * u2;
    double w1 = A[3] * u0 + A[4] * u1 + A[5] * u2;
    double w2 = A[6] * u0 + A[7] * u1 + A[8] * u2;
    double c0 = b2 * e[2] - b3 * e[1], c1 = b3 * e[0] - b1 * e[2], c2 = b1 * e[1] - b2 * e[0];
    beta_dot(b0, b1, b2, b3, w0, w1, w2, out);
    out[4] = e[0] - (w1 * H2 - w2 * H1);
    out[5] = e[1] - (w2 * H0 - w0 * H2);
    out[6] = e[2] - (w0 * H1 - w1 * H0);
    out[7] = e[0] + 2.0 * (b0 * c0 + b2 * c2 - b3 * c1);
    out[8] = e[1] + 2.0 * (b0 * c1 + b3 * c0 - b1 * c2);
    out[9] = e[2] + 2.0 * (b0 * c2 + b1 * c1 - b2 * c0);
}

/* spacecraft.propagate_disturbed's own path (a non-zero external torque) */
static void propagate_disturbed(const double *A, const double *g, const double *d, const double *e,
                                double dt, long substeps, double *y)
{
    double h = dt / substeps, p[10], q[10], r[10], u[10], s[10];
    for (long k = 0; k < substeps; k++) {
        double t = k * h;
        disturbed_rhs(A, g, d, e, t, y, p);
        rk4_stage(s, y, 0.5 * h, p, 10);
        disturbed_rhs(A, g, d, e, t + 0.5 * h, s, q);
        rk4_stage(s, y, 0.5 * h, q, 10);
        disturbed_rhs(A, g, d, e, t + 0.5 * h, s, r);
        rk4_stage(s, y, h, r, 10);
        disturbed_rhs(A, g, d, e, t + h, s, u);
        rk4_combine(y, 10, h, p, q, r, u);
    }
}

/* Spacecraft.advance (spacecraft.propagate_disturbed, which takes propagate_momentum's path without an
 * external torque), then CmgSlave._step's check that the state stayed finite */
static int spacecraft_advance(SpacecraftCtx *c, double dt)
{
    double y[10], steps = ceil(dt / c->max_substep - 1e-9);
    long substeps = steps < 1.0 ? 1 : (long)steps;     /* max(1, math.ceil(...)) */
    int disturbed = 0;
    if (!c->started || !(steps < 1e9))
        return DECLINED;
    for (int i = 0; i < 3; i++)
        disturbed |= c->torque_ext[i] != 0.0;
    for (int i = 0; i < 4; i++)
        y[i] = c->q[i];
    for (int i = 0; i < 3; i++) {
        y[4 + i] = c->H[i];
        y[7 + i] = 0.0;
    }
    if (disturbed)
        propagate_disturbed(c->inertia_inv, c->h_cmg, c->torque_cmg, c->torque_ext, dt, substeps, y);
    else
        propagate_momentum(c->inertia_inv, c->h_cmg, c->torque_cmg, dt, substeps, y);
    if (renormalized(y) != OK)
        return DECLINED;
    for (int i = 0; i < 3; i++)
        y[7 + i] = c->impulse[i] + y[7 + i];
    for (int i = 0; i < 10; i++)
        if (!isfinite(y[i]))
            return DECLINED;
    for (int i = 0; i < 4; i++)
        c->q[i] = y[i];
    for (int i = 0; i < 3; i++) {
        c->H[i] = y[4 + i];
        c->impulse[i] = y[7 + i];
    }
    return OK;
}

/* CmgSlave.do_step of the Spacecraft from t to t + dt; all or nothing: a commanded target, whose outputs
 * are not compiled, declines before the state moves */
int spacecraft_step(SpacecraftCtx *c)
{
    if (!spacecraft_inputs_finite(c) || commanded_target(c) || spacecraft_advance(c, c->dt) != OK)
        return DECLINED;
    c->t = c->t + c->dt;
    return spacecraft_outputs(c);
}

/* ------------------------------------------------------------------ SteeringLaw (fmus/steering) */

/* the laws compiled here, by their codes in cmgphysics.steering.LAWS */
#define LAW_PSEUDOINVERSE 0
#define LAW_SR 1
#define LAW_GSR 2
#define LAW_EXTENDED_JACOBIAN 3
#define LAW_SCALED_NULL_MOTION 4
#define LAW_LOCAL_GRADIENT 5
#define LAW_SDA 6
#define LAW_ODSR 7
#define LAW_DSEA 8
#define LAW_PREDICTIVE 9

/* a law and its parameters (cmgphysics.steering.SteeringParams, those the compiled laws read) */
typedef struct {
    long law;
    double rate_norm_max, C, p, alpha0, mu, gsr_eps0, gsr_omega, gradient_gain, ej_gain;
    double sda_sv_min, sda_eta, dsea_sv_acp, dsea_d0, dsea_tau_min, dsea_tau_max, dsea_zeta;
    double pred_null_rate, pred_horizon, pred_step, pred_commit_step, pred_commit_max, pred_margin, pred_margin_rel;
    const double *gsr_phase;            /* 3 */
    const double *odsr_weights;         /* n: W_i of the o-DSR inverse */
    const double *gimbal_axes;          /* 3 n, unit by unit (RotorArray.axes; NULL: none) */
} Law;

/* a DSEA memory (dsea.DseaMemory) of n gimbals: its length (the gimbals it is for; 0: none), then theta (n)
 * and gs (n), 1 + 2 n doubles (fmus/kernels.py's memory_size); MEMORY_SIZE holds any */
#define MEMORY_SIZE (1 + 2 * MAX_GIMBALS)

typedef struct {
    double t, dt;
    long n;
    const double *w, *a, *b;            /* the flight software's model of the array, as ArrayCtx */
    Law law;
    const double *torque_cmd, *angle;   /* inputs */
    const unsigned char *failed;
    double *rate_cmd, *m, *det_je, *torque_out;     /* outputs */
    double *memory;     /* DSEA's memory: the committed one, then the one the last evaluation made (1 + 2 n each) */
} SteerCtx;

/* steering.pseudoinverse_solution given J J^T; DECLINED where it falls back to numpy's lstsq */
static int pseudoinverse(const double *J, long n, const double *M, const double *tau, double *out)
{
    double y[3];
    if (solve3(M, tau, y) != OK)
        return DECLINED;
    tmatvec(J, n, y, out);
    return OK;
}

/* steering.sr_inverse (E NULL) and gsr_inverse: J^T (J J^T + lam E)^-1 tau, lam = sr_weight */
static int sr_inverse(const Law *c, const double *J, long n, const double *M, const double *tau,
                      const double *E, double *out)
{
    double lam = c->alpha0 * exp(-c->mu * det3(M)), S[9], y[3];
    if (!isfinite(lam))
        return DECLINED;            /* math.exp overflowed: OverflowError */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            S[3 * i + j] = M[3 * i + j] + lam * (E != NULL ? E[3 * i + j] : (double)(i == j));
    if (solve3(S, tau, y) != OK)
        return DECLINED;
    tmatvec(J, n, y, out);
    return OK;
}

/* steering.gsr_dither (m = 3) */
static int gsr_dither(const Law *c, double t, double *E)
{
    double e[3];
    for (int i = 0; i < 3; i++) {
        double x = c->gsr_omega * t + c->gsr_phase[i];
        if (!isfinite(x))
            return DECLINED;        /* math.sin raises ValueError */
        e[i] = c->gsr_eps0 * sin(x);
    }
    double rows[9] = {1.0, e[2], e[1], e[2], 1.0, e[0], e[1], e[0], 1.0};
    for (int i = 0; i < 9; i++)
        E[i] = rows[i];
    return OK;
}

/* steering.scaled_null_motion, eqs. 5.3-5.5 */
static int scaled_null_motion(const Law *c, const double *J, long n, const double *M, const double *tau,
                              double *out, double *det_je)
{
    double N[4], nn, dj, pw, k;
    if (pseudoinverse(J, n, M, tau, out) != OK)
        return DECLINED;
    if (n <= 3) {
        *det_je = n == 3 ? det3(J) : 0.0;
        return OK;
    }
    if (n != 4)
        return DECLINED;            /* refused when the parameters are applied */
    null_vector4(J, N);
    nn = norm(N, 4);
    if (nn == 0.0) {
        *det_je = 0.0;
        return OK;
    }
    dj = pow(-1.0, (double)(n + 1)) * nn;
    *det_je = dj;
    double base = norm(out, n);
    if (base == 0.0 && c->p < 0.0)
        return DECLINED;            /* 0.0 ** p < 0: ZeroDivisionError */
    pw = pow(base, c->p);
    if (!isfinite(pw) && isfinite(base))
        return DECLINED;            /* OverflowError */
    k = c->C * dj * pw / nn;
    for (long i = 0; i < n; i++)
        out[i] = out[i] + k * N[i];
    return OK;
}

/* SteeringLaw.compute_outputs with no failed gimbal and a compiled law: steering.steer (the law, its
 * limit_rate, det_je and m), then the command's torque J rate */
/* steering.normalized_jacobian: A = J / h (3 x n), h the mean wheel momentum (kinematics.reference_momentum)
 * of the wheels w, returned */
static double normalized_jacobian(const double *J, long n, const double *w, double *A)
{
    double h = py_sum(w, n) / n;
    for (long i = 0; i < 3 * n; i++)
        A[i] = J[i] / h;
    return h;
}

/* steering.odsr_inverse (Wie 2005; Valk et al. 2018, eqs. 60-63): (1/h) W A^T (A W A^T + lam E(t))^-1 tau
 * with A = J / h (normalized_jacobian), W the weights on the diagonal and lam = alpha0 exp(-mu det(A A^T))
 * off it */
static int odsr_inverse(const Law *c, const double *J, long n, const double *w, const double *tau, double t,
                        double *out)
{
    double A[3 * MAX_GIMBALS], AW[3 * MAX_GIMBALS], p[MAX_GIMBALS], G[9], M[9], E[9], S[9], y[3], h, lam;
    h = normalized_jacobian(J, n, w, A);
    gram(A, n, G);
    lam = c->alpha0 * exp(-c->mu * det3(G));
    if (!isfinite(lam))
        return DECLINED;
    for (int r = 0; r < 3; r++)
        for (long j = 0; j < n; j++) {
            for (long k = 0; k < n; k++)
                p[k] = A[r * n + k] * (k == j ? c->odsr_weights[k] : lam);
            AW[r * n + j] = py_sum(p, n);
        }
    for (int i = 0; i < 3; i++)
        for (int l = 0; l < 3; l++)
            M[3 * i + l] = py_dot(AW + i * n, 1, A + l * n, 1, n);
    if (gsr_dither(c, t, E) != OK)
        return DECLINED;
    for (int i = 0; i < 9; i++)
        S[i] = M[i] + lam * E[i];
    if (solve3(S, tau, y) != OK)
        return DECLINED;
    tmatvec(AW, n, y, out);
    for (long k = 0; k < n; k++)
        out[k] = out[k] / h;
    return OK;
}

/* steering.local_gradient: J+ tau + k (grad m - J^T (J J^T)^-1 J grad m) */
static int local_gradient(const Law *c, long n, const double *w, const double *a, const double *b,
                          const double *sigma, const double *J, const double *M, const double *tau, double *out)
{
    double g[MAX_GIMBALS], Jg[3], y[3], back[MAX_GIMBALS];
    gradient_of_m(n, w, a, b, sigma, J, M, g);
    matvec(J, n, g, Jg);
    if (solve3(M, Jg, y) != OK)
        return DECLINED;            /* numpy's pinv */
    tmatvec(J, n, y, back);
    if (pseudoinverse(J, n, M, tau, out) != OK)
        return DECLINED;
    for (long i = 0; i < n; i++)
        out[i] = out[i] + c->gradient_gain * (g[i] - back[i]);
    return OK;
}

/* steering.optimality_value of four gimbals: G = grad m . N */
static double optimality_value(const double *w, const double *a, const double *b, const double *sigma)
{
    double h[3], J[12], M[9], g[4], N[4];
    momentum_jacobian(4, w, a, b, sigma, h, J);
    gram(J, 4, M);
    gradient_of_m(4, w, a, b, sigma, J, M, g);
    null_vector4(J, N);
    return py_dot(g, 1, N, 1, 4);
}

#define OPTIMALITY_STEP 1e-6    /* steering.OPTIMALITY_STEP */
#define JE_COND_MAX 1e12        /* steering.JE_COND_MAX */

/* steering.extended_jacobian on three or four gimbals: J_e = [J; dG/dsigma], solved for [tau; -k G];
 * DECLINED where the Python takes numpy's least squares (cond(J_e) > JE_COND_MAX) */
static int extended_jacobian(const Law *c, long n, const double *w, const double *a, const double *b,
                             const double *sigma, const double *J, const double *M, const double *tau,
                             double *out, double *det_je)
{
    double G, Je[16], rhs[4], x[4], big, small, det;
    int solved;
    if (n == 3) {
        *det_je = det3(J);
        return pseudoinverse(J, n, M, tau, out);
    }
    if (n != 4)
        return DECLINED;            /* several null directions: numpy's SVD basis */
    for (long i = 0; i < 4; i++) {
        double up[4], down[4];
        for (long j = 0; j < 4; j++)
            up[j] = down[j] = sigma[j];
        up[i] = sigma[i] + OPTIMALITY_STEP;
        down[i] = sigma[i] - OPTIMALITY_STEP;
        Je[12 + i] = (optimality_value(w, a, b, up) - optimality_value(w, a, b, down)) / (2.0 * OPTIMALITY_STEP);
    }
    G = optimality_value(w, a, b, sigma);
    for (int i = 0; i < 12; i++)
        Je[i] = J[i];
    for (int i = 0; i < 3; i++)
        rhs[i] = tau[i];
    rhs[3] = -c->ej_gain * G;
    solved = solve_det(Je, 4, rhs, &det, x) == OK;
    if (singular_value_range(Je, 4, 4, &big, &small) != OK)
        return DECLINED;
    if (!solved || !(small * JE_COND_MAX >= big))
        return DECLINED;            /* numpy's lstsq */
    *det_je = det;
    for (int i = 0; i < 4; i++)
        out[i] = x[i];
    return OK;
}

/* dsea.damping, eq. 40, and the kappa_j of eq. 26: sv^2 exp(eta (sv^2 - s2)); DECLINED where a part is
 * not finite (math.exp's OverflowError, or a value the Python would have to carry as inf) */
static int squared_exp(double sv, double eta, double s2, double *out)
{
    double sv2 = sv * sv, e = exp(eta * (sv2 - s2));
    if (!isfinite(sv2) || !isfinite(e))
        return DECLINED;
    *out = sv2 * e;
    return OK;
}

#define INVERSE_FLOOR 1e-300          /* dsea.INVERSE_FLOOR */
#define ANTI_SATURATION_REL 1e-12     /* dsea.ANTI_SATURATION_REL */

/* dsea.filtered_inverse of F (3 x n, row-major), eqs. 39-40: F° (n x 3, row-major), U (U[3 j + k]) and S */
static int filtered_inverse(const Law *c, const double *F, long n, double *Fo, double *U, double *S)
{
    double M[9], d[3], ev[3], shifted[3], inv[3], P[9], alpha, s2;
    gram(F, n, M);
    if (symmetric_eigen(M, 3, d, U) != OK)
        return DECLINED;
    for (int j = 0; j < 3; j++) {
        ev[j] = 0.0 > d[j] ? 0.0 : d[j];        /* max(x, 0.0) */
        S[j] = sqrt(ev[j]);
        shifted[j] = ev[j];
    }
    s2 = S[2] * S[2];
    if (!isfinite(s2) || squared_exp(c->sda_sv_min, c->sda_eta, s2, &alpha) != OK)
        return DECLINED;
    shifted[2] = shifted[2] + alpha;
    for (int j = 0; j < 3; j++)
        inv[j] = shifted[j] > INVERSE_FLOOR ? 1.0 / shifted[j] : 0.0;
    for (int r = 0; r < 3; r++)
        for (int k = 0; k < 3; k++) {
            double acc = 0.0;
            for (int j = 0; j < 3; j++)
                acc = acc + U[3 * j + r] * inv[j] * U[3 * j + k];
            P[3 * r + k] = acc;
        }
    for (long k = 0; k < n; k++)
        for (int col = 0; col < 3; col++) {
            double acc = 0.0;
            for (int r = 0; r < 3; r++)
                acc = acc + F[r * n + k] * P[3 * r + col];
            Fo[3 * k + col] = acc;
        }
    return OK;
}

/* normalized_jacobian, then dsea.filtered_inverse of F = J / h: the part SDA and DSEA share */
static int normalized_filtered_inverse(const Law *c, const double *J, long n, const double *w, double *F,
                                       double *h, double *Fo, double *U, double *S)
{
    if (n < 3 || n > MAX_GIMBALS)
        return DECLINED;            /* steer_outputs and the reference loops have refused it already */
    *h = normalized_jacobian(J, n, w, F);
    return filtered_inverse(c, F, n, Fo, U, S);
}

/* steering.sda_inverse (Ford and Hall 2000; Valk et al. 2018, eqs. 39-40): F° tau / h */
static int sda_inverse(const Law *c, const double *J, long n, const double *w, const double *tau, double *out)
{
    double F[3 * MAX_GIMBALS], Fo[3 * MAX_GIMBALS], U[9], S[3], h;
    if (normalized_filtered_inverse(c, J, n, w, F, &h, Fo, U, S) != OK)
        return DECLINED;
    for (long k = 0; k < n; k++)
        out[k] = py_dot(Fo + 3 * k, 1, tau, 1, 3) / h;
    return OK;
}

/* dsea.tracking_defect, eqs. 24-26: sqrt(sum_j ((1 - z_j) (u_j . tauhat))^2) */
static int tracking_defect(const Law *c, const double *U, const double *S, const double *tau_hat, double *out)
{
    double terms[3];
    for (int j = 0; j < 3; j++) {
        double s2 = S[j] * S[j], kappa, x;
        if (squared_exp(c->dsea_sv_acp, c->sda_eta, s2, &kappa) != OK)
            return DECLINED;
        x = (1.0 - s2 / (s2 + kappa)) * py_dot(U + 3 * j, 1, tau_hat, 1, 3);
        terms[j] = x * x;
    }
    *out = sqrt(py_sum(terms, 3));
    return OK;
}

/* dsea._torque_norm: |sum_i signs_i ra_i| over k gimbals (eqs. 52-53); ra 3 per gimbal */
static double torque_norm(const double *signs, const double *ra, long k)
{
    double out[3];
    for (int col = 0; col < 3; col++) {
        double acc = 0.0;
        for (long i = 0; i < k; i++)
            acc = acc + signs[i] * ra[3 * i + col];
        out[col] = acc * acc;
    }
    return sqrt(py_sum(out, 3));
}

/* sign pattern `index` of k gimbals (dsea._patterns, singularity.sign_patterns' order): -1 where the bit of
 * the gimbal is set, the first gimbal the most significant */
static void sign_pattern(long index, long k, double *signs)
{
    for (long i = 0; i < k; i++)
        signs[i] = (index >> (k - 1 - i)) & 1 ? -1.0 : 1.0;
}

/* dsea.secondary_rates (eqs. 45-53, Algorithms 1-2): gs (n) and the new memory (MEMORY_SIZE) from the old */
static int secondary_rates(const Law *c, long n, const double *a, const double *b, const double *sigma,
                           const double *tau, const double *U, const double *S, double h, const double *memory,
                           double *gs, double *memory_out)
{
    double sq[3], tn, proj[MAX_GIMBALS], scale, p1, p2, p3, tau_hat[3], defect, mag[MAX_GIMBALS];
    double ra[3 * MAX_GIMBALS], signs[MAX_GIMBALS], theta[MAX_GIMBALS], best_cost = INFINITY;
    const double *g = c->gimbal_axes;
    long anti[MAX_GIMBALS], k = 0, best = 0, patterns;
    int known, kept;
    if (g == NULL)
        return DECLINED;            /* the planar analog */
    for (int r = 0; r < 3; r++)
        sq[r] = tau[r] * tau[r];
    tn = sqrt(py_sum(sq, 3));
    for (long i = 0; i < n; i++) {
        double cs = cos(sigma[i]), sn = sin(sigma[i]), hh[3];
        for (int r = 0; r < 3; r++)
            hh[r] = a[3 * i + r] * cs + b[3 * i + r] * sn;
        proj[i] = py_dot(tau, 1, hh, 1, 3);
        if (proj[i] < -ANTI_SATURATION_REL * tn)
            anti[k++] = i;          /* eq. 51 */
    }
    for (long i = 0; i < n; i++)
        gs[i] = 0.0;
    for (long i = 0; i < MEMORY_SIZE; i++)
        memory_out[i] = 0.0;        /* none */
    if (tn < c->dsea_tau_min || k == 0)
        return OK;
    p1 = pow(tn / c->dsea_tau_max, c->dsea_zeta);
    p2 = pow(tn, 3.0);
    p3 = pow(c->dsea_tau_min, 3.0);
    if (!isfinite(p1) || !isfinite(p2) || !isfinite(p3))
        return DECLINED;            /* OverflowError: the Python's FloatingPointError */
    scale = c->dsea_d0 * p1 / (p2 + p3);
    for (int r = 0; r < 3; r++)
        tau_hat[r] = tau[r] / tn;
    if (tracking_defect(c, U, S, tau_hat, &defect) != OK)
        return DECLINED;
    defect = defect * tn;
    for (long j = 0; j < k; j++) {
        long i = anti[j];
        const double *gi = g + 3 * i;
        double cr[3], g_tau, size, coef, csq[3];
        mag[j] = scale * (proj[i] * proj[i]) * defect;          /* eq. 46 */
        cr[0] = tau[1] * gi[2] - tau[2] * gi[1];                 /* tau x g_i */
        cr[1] = tau[2] * gi[0] - tau[0] * gi[2];
        cr[2] = tau[0] * gi[1] - tau[1] * gi[0];
        g_tau = tau[0] * gi[0] + tau[1] * gi[1] + tau[2] * gi[2];
        for (int r = 0; r < 3; r++)
            csq[r] = cr[r] * cr[r];
        size = sqrt(py_sum(csq, 3));
        coef = h * scale * tn * (tn * tn - g_tau * g_tau);      /* eq. 47 */
        for (int r = 0; r < 3; r++)
            ra[3 * j + r] = coef * (size > 0.0 ? cr[r] / size : 0.0);
    }
    patterns = 1L << k;
    for (long index = 0; index < patterns; index++) {
        double cost;
        sign_pattern(index, k, signs);
        cost = torque_norm(signs, ra, k);
        if (index == 0 || cost < best_cost) {
            best = index;
            best_cost = cost;
        }
    }
    sign_pattern(best, k, theta);
    known = memory[0] == (double)n;     /* a memory of another length counts as none */
    kept = known;                   /* the previous signs are on exactly the anti-saturated gimbals */
    if (kept) {
        long j = 0;
        for (long i = 0; i < n && kept; i++)
            if (memory[1 + i] != 0.0) {
                if (j >= k || anti[j] != i)
                    kept = 0;
                j++;
            }
        if (j != k)
            kept = 0;
    }
    if (kept) {
        double prev[MAX_GIMBALS];
        for (long j = 0; j < k; j++)
            prev[j] = memory[1 + anti[j]];
        kept = fabs(best_cost - torque_norm(prev, ra, k)) < c->dsea_tau_min;
        if (kept)
            for (long j = 0; j < k; j++)
                theta[j] = prev[j];         /* Algorithm 2: keep the previous signs */
    }
    if (!kept) {
        double trial[MAX_GIMBALS], closer[MAX_GIMBALS], away[MAX_GIMBALS];
        for (long i = 0; i < n; i++)
            trial[i] = 0.0;
        for (long j = 0; j < k; j++)
            trial[anti[j]] = theta[j] * mag[j];
        for (long i = 0; i < n; i++) {
            double y = known ? memory[1 + n + i] : 0.0;
            closer[i] = (trial[i] - y) * (trial[i] - y);
            away[i] = (trial[i] + y) * (trial[i] + y);
        }
        if (!(py_sum(closer, n) < py_sum(away, n)))
            for (long j = 0; j < k; j++)
                theta[j] = -theta[j];
    }
    memory_out[0] = (double)n;
    for (long j = 0; j < k; j++) {
        gs[anti[j]] = theta[j] * mag[j];
        memory_out[1 + anti[j]] = theta[j];
        memory_out[1 + n + anti[j]] = gs[anti[j]];
    }
    return OK;
}

/* steering.dsea_law (Valk, Berry and Vallery 2018, eq. 38): F° tau / h + gs - F° F gs, and the new memory */
static int dsea_law(const Law *c, const double *J, long n, const double *w, const double *a, const double *b,
                    const double *sigma, const double *tau, const double *memory, double *out, double *memory_out)
{
    double F[3 * MAX_GIMBALS], Fo[3 * MAX_GIMBALS], U[9], S[3], gs[MAX_GIMBALS], Fg[3], h;
    if (normalized_filtered_inverse(c, J, n, w, F, &h, Fo, U, S) != OK)
        return DECLINED;
    if (secondary_rates(c, n, a, b, sigma, tau, U, S, h, memory, gs, memory_out) != OK)
        return DECLINED;
    for (int r = 0; r < 3; r++)
        Fg[r] = py_dot(F + r * n, 1, gs, 1, n);
    for (long k = 0; k < n; k++)
        out[k] = py_dot(Fo + 3 * k, 1, tau, 1, 3) / h + gs[k] - py_dot(Fo + 3 * k, 1, Fg, 1, 3);
    return OK;
}

/* ------------------------------------------------------------------ steering.predictive_null_motion */

/* steering.prediction_plan: K (returned; 0 where the Python raises ValueError), the commit lengths in
 * steps (*count of them, in order) and the longest of them */
static long prediction_plan(const Law *c, long *commits, long *count, long *longest)
{
    double K = c->pred_step > 0.0 ? nearbyint(c->pred_horizon / c->pred_step) : 0.0;
    long k, steps;
    if (!(K >= 1.0 && K <= PREDICTION_STEPS_MAX))
        return 0;
    *count = 0;
    for (k = 1; c->pred_commit_step > 0.0 && k * c->pred_commit_step <= c->pred_commit_max * (1 + 1e-12); k++) {
        if (k > PREDICTION_COMMITS_MAX)
            return 0;
        double x = nearbyint(k * c->pred_commit_step / c->pred_step);
        long len = x < 1.0 ? 1 : x > K ? (long)K : (long)x, seen = 0;
        for (long j = 0; j < *count; j++)
            seen |= commits[j] == len;
        if (!seen)
            commits[(*count)++] = len;
    }
    if (*count == 0)
        return 0;
    steps = (long)K;          /* steering.prediction_steps */
    *longest = 0;
    for (long j = 0; j < *count; j++) {
        steps += 2 * ((long)K - commits[j]);
        if (commits[j] > *longest)
            *longest = commits[j];
    }
    if (steps + 2 * *longest > PREDICTION_STEPS_MAX)
        return 0;
    return (long)K;
}

/* steering._tracking_rate: the SR inverse on A = J / h, (1/h) A^T (A A^T + alpha I)^-1 tau */
static int tracking_rate(const Law *c, const double *J, long n, const double *w, const double *tau, double *out)
{
    double A[3 * MAX_GIMBALS], M[9], h;
    if (n < 1 || n > MAX_GIMBALS)
        return DECLINED;            /* not reached: steer_outputs takes 3 to MAX_GIMBALS gimbals */
    h = normalized_jacobian(J, n, w, A);
    gram(A, n, M);
    if (sr_inverse(c, A, n, M, tau, NULL, out) != OK)
        return DECLINED;
    for (long i = 0; i < n; i++)
        out[i] = out[i] / h;
    return OK;
}

/* steering._with_null_motion: rate + speed N / |N| (rate kept where N = 0), n = 4 */
static void with_null_motion(const double *J, double *rate, double speed)
{
    double N[4], nn, k;
    null_vector4(J, N);
    nn = norm(N, 4);
    if (nn == 0.0)
        return;
    k = speed / nn;
    for (int i = 0; i < 4; i++)
        rate[i] = rate[i] + k * N[i];
}

/* steering._predicted_step (n = 4): sigma advanced by pred_step in place, *e the step's relative error */
static int predicted_step(const Law *c, const double *w, const double *a, const double *b, double *sigma,
                          const double *tau, double tn, double null_sign, double *e)
{
    double h[3], J[12], r[4], d[3], rn;
    momentum_jacobian(4, w, a, b, sigma, h, J);
    if (tracking_rate(c, J, 4, w, tau, r) != OK)
        return DECLINED;
    if (null_sign != 0.0)
        with_null_motion(J, r, null_sign * c->pred_null_rate);
    rn = norm(r, 4);
    if (!isfinite(rn))
        return DECLINED;            /* FloatingPointError */
    if (rn > c->rate_norm_max) {
        double s = c->rate_norm_max / rn;
        for (int i = 0; i < 4; i++)
            r[i] = r[i] * s;
    }
    matvec(J, 4, r, d);
    for (int i = 0; i < 3; i++)
        d[i] = d[i] - tau[i];
    *e = norm(d, 3) / tn;
    for (int i = 0; i < 4; i++)
        sigma[i] = sigma[i] + c->pred_step * r[i];
    return OK;
}

/* track from sigma (n = 4, in place) for `steps` steps, adding each step's pred_step x e to *cost */
static int predict(const Law *c, const double *w, const double *a, const double *b, double *sigma,
                   const double *tau, double tn, double null_sign, long steps, double *cost)
{
    double e;
    for (long k = 0; k < steps; k++) {
        if (predicted_step(c, w, a, b, sigma, tau, tn, null_sign, &e) != OK)
            return DECLINED;
        *cost += c->pred_step * e;
    }
    return OK;
}

/* steering.predictive_null_motion: the SR rate, plus the null motion of the cheapest predicted candidate
 * (steering.prediction_costs, in its order; the first of equal costs) where it saves more than
 * pred_margin + pred_margin_rel x tracking's cost */
static int predictive_null_motion(const Law *c, const double *J, long n, const double *w, const double *a,
                                  const double *b, const double *sigma, const double *tau, double *out)
{
    long commits[PREDICTION_COMMITS_MAX], count, K, longest;
    double s[4], ts[4], tn, cost0 = 0.0, best, best_sign = 0.0, tails[2][PREDICTION_COMMITS_MAX];
    if (tracking_rate(c, J, n, w, tau, out) != OK)
        return DECLINED;
    tn = norm(tau, 3);
    if (n != 4 || tn == 0.0)
        return n == 4 || n == 3 ? OK : DECLINED;    /* n > 4: refused when the parameters are applied */
    K = prediction_plan(c, commits, &count, &longest);
    if (K == 0)
        return DECLINED;            /* ValueError */
    for (int i = 0; i < 4; i++)
        s[i] = sigma[i];
    if (predict(c, w, a, b, s, tau, tn, 0.0, K, &cost0) != OK)
        return DECLINED;
    for (int side = 0; side < 2; side++) {
        double sign = side == 0 ? 1.0 : -1.0, cost = 0.0, e;
        for (int i = 0; i < 4; i++)
            s[i] = sigma[i];
        for (long k = 0; k < longest; k++) {
            if (predicted_step(c, w, a, b, s, tau, tn, sign, &e) != OK)
                return DECLINED;
            cost += c->pred_step * e;
            for (long j = 0; j < count; j++) {
                if (commits[j] != k + 1)
                    continue;
                double tc = cost;
                for (int i = 0; i < 4; i++)
                    ts[i] = s[i];
                if (predict(c, w, a, b, ts, tau, tn, 0.0, K - k - 1, &tc) != OK)
                    return DECLINED;
                tails[side][j] = tc;
            }
        }
    }
    best = cost0;
    for (long j = 0; j < count; j++)
        for (int side = 0; side < 2; side++)
            if (tails[side][j] < best) {
                best = tails[side][j];
                best_sign = side == 0 ? 1.0 : -1.0;
            }
    if (!(cost0 - best > c->pred_margin + c->pred_margin_rel * cost0))
        return OK;
    with_null_motion(J, out, best_sign * c->pred_null_rate);
    return OK;
}

/* steering.steer with J = J(sigma) given (and h, J from momentum_jacobian): the law at time t, its
 * limit_rate, det_je and m; rate (n) is the limited rate.  DSEA reads its memory from `memory` and writes
 * the new one to `memory_out` (MEMORY_SIZE each; the other laws touch neither) */
static int steer(const Law *c, long n, const double *w, const double *a, const double *b, const double *sigma,
                 const double *J, const double *tau, double t, const double *memory, double *memory_out,
                 double *rate, double *m, double *det_je)
{
    double M[9], E[9], rn, d = NAN;
    int status;
    gram(J, n, M);
    switch (c->law) {
    case LAW_PSEUDOINVERSE:
        status = pseudoinverse(J, n, M, tau, rate);
        break;
    case LAW_SR:
        status = sr_inverse(c, J, n, M, tau, NULL, rate);
        break;
    case LAW_GSR:
        status = gsr_dither(c, t, E);
        if (status == OK)
            status = sr_inverse(c, J, n, M, tau, E, rate);
        break;
    case LAW_EXTENDED_JACOBIAN:
        status = extended_jacobian(c, n, w, a, b, sigma, J, M, tau, rate, &d);
        break;
    case LAW_SCALED_NULL_MOTION:
        status = scaled_null_motion(c, J, n, M, tau, rate, &d);
        break;
    case LAW_LOCAL_GRADIENT:
        status = local_gradient(c, n, w, a, b, sigma, J, M, tau, rate);
        break;
    case LAW_SDA:
        status = sda_inverse(c, J, n, w, tau, rate);
        break;
    case LAW_ODSR:
        status = odsr_inverse(c, J, n, w, tau, t, rate);
        break;
    case LAW_DSEA:
        status = dsea_law(c, J, n, w, a, b, sigma, tau, memory, rate, memory_out);
        break;
    case LAW_PREDICTIVE:
        status = predictive_null_motion(c, J, n, w, a, b, sigma, tau, rate);
        break;
    default:
        return DECLINED;
    }
    if (status != OK)
        return DECLINED;
    /* steering.limit_rate */
    rn = norm(rate, n);
    if (!isfinite(rn))
        return DECLINED;            /* FloatingPointError */
    if (rn > c->rate_norm_max) {
        double s = c->rate_norm_max / rn;
        for (long i = 0; i < n; i++)
            rate[i] = rate[i] * s;
    }
    if (isnan(d)) {                 /* the det_je of a law that sets none */
        if (n == 4) {
            double N[4];
            null_vector4(J, N);
            d = pow(-1.0, (double)(n + 1)) * norm(N, 4);
        } else if (n == 3) {
            d = det3(J);
        }
    }
    *det_je = d;
    *m = det3(M);
    if (0.0 > *m)
        *m = 0.0;                   /* max(det, 0.0) */
    *m = sqrt(*m);
    return OK;
}

/* SteeringLaw.compute_outputs with no failed gimbal and a compiled law: the outputs, and DSEA's memory
 * made from the committed one (SteeringLaw._pending), written only with them */
int steer_outputs(SteerCtx *c)
{
    long n = c->n;
    double h[3], J[3 * MAX_GIMBALS], rate[MAX_GIMBALS], torque[3], m, det_je, made[MEMORY_SIZE];
    if (n > MAX_GIMBALS || n < 3 || !finite(c->torque_cmd, 3) || !finite(c->angle, n))
        return DECLINED;
    for (long i = 0; i < n; i++)
        if (c->failed[i])
            return DECLINED;
    momentum_jacobian(n, c->w, c->a, c->b, c->angle, h, J);
    if (steer(&c->law, n, c->w, c->a, c->b, c->angle, J, c->torque_cmd, c->t, c->memory, made, rate, &m,
              &det_je) != OK)
        return DECLINED;
    if (c->law.law == LAW_DSEA)
        for (long i = 0; i < 1 + 2 * n; i++)
            c->memory[1 + 2 * n + i] = made[i];
    matvec(J, n, rate, torque);
    for (long i = 0; i < n; i++)
        c->rate_cmd[i] = rate[i];
    for (int r = 0; r < 3; r++)
        c->torque_out[r] = torque[r];
    *c->m = m;
    *c->det_je = det_je;
    return OK;
}

/* CmgSlave.do_step of the SteeringLaw from t to t + dt: SteeringLaw.advance (DSEA's memory made by the
 * last evaluation becomes the committed one; where the outputs then decline, the Python step does the same
 * again), then the outputs at t + dt */
int steer_step(SteerCtx *c)
{
    if (c->law.law == LAW_DSEA && c->n <= MAX_GIMBALS)
        for (long i = 0; i < 1 + 2 * c->n; i++)
            c->memory[i] = c->memory[1 + 2 * c->n + i];
    c->t = c->t + c->dt;
    return steer_outputs(c);
}

/* ------------------------------------------------------------------ the monolithic reference (cmgphysics.simulate) */

typedef struct {
    long n, nsteps, every;
    double dt;
    const double *w, *a, *b;            /* the array, as ArrayCtx */
    Law law;
    /* open loop: the request at t_k, t_k + dt/2 and t_k + dt of each step k (9 nsteps), then at nsteps dt */
    const double *torque;
    /* closed loop (inertia NULL: open loop); the target is fixed and there is no external torque */
    const double *inertia, *inertia_inv, *K;
    double k;
    const double *q_target;
    double *y;          /* the state: sigma (n), then in closed loop q (4) and omega (3); initial, then final */
    long rows;          /* rows recorded (nsteps / every + 2 at most) */
    double *t, *sigma, *rate, *tau, *hdot, *h, *m, *det_je;      /* the records: rows of n, 3 or 1 */
    double *q, *omega, *V, *att_error;                           /* closed loop */
} RefCtx;

/* the steered rate of gimbal angles s for the request tau at t, with h, J and their delivered hdot; a
 * stateful law (DSEA) steers with `memory` and writes the memory it makes to memory_out */
static int reference_rate(const RefCtx *c, const double *s, const double *tau, double t, const double *memory,
                          double *memory_out, double *rate, double *m, double *det_je, double *h, double *J,
                          double *hdot)
{
    momentum_jacobian(c->n, c->w, c->a, c->b, s, h, J);
    if (steer(&c->law, c->n, c->w, c->a, c->b, s, J, tau, t, memory, memory_out, rate, m, det_je) != OK)
        return DECLINED;
    matvec(J, c->n, rate, hdot);
    return OK;
}

/* one row of the records, steered with the step's memory; the part both loops share */
static int reference_record(RefCtx *c, double t, const double *s, const double *tau, const double *memory)
{
    long n = c->n, r = c->rows;
    double rate[MAX_GIMBALS], h[3], J[3 * MAX_GIMBALS], hdot[3], m, det_je, made[MEMORY_SIZE];
    if (reference_rate(c, s, tau, t, memory, made, rate, &m, &det_je, h, J, hdot) != OK)
        return DECLINED;
    c->t[r] = t;
    for (long i = 0; i < n; i++) {
        c->sigma[r * n + i] = s[i];
        c->rate[r * n + i] = rate[i];
    }
    for (int i = 0; i < 3; i++) {
        c->tau[r * 3 + i] = tau[i];
        c->hdot[r * 3 + i] = hdot[i];
        c->h[r * 3 + i] = h[i];
    }
    c->m[r] = m;
    c->det_je[r] = det_je;
    c->rows = r + 1;
    return OK;
}

/* the stateful law's memory in the reference loops, advanced once per step as the FMU does: `now` steers
 * the whole step, `after` is the one the step's first evaluation (at its start) makes */
typedef struct {
    double now[MEMORY_SIZE], after[MEMORY_SIZE], scratch[MEMORY_SIZE];
} Memories;

static void memories_start(Memories *mem)
{
    for (long i = 0; i < MEMORY_SIZE; i++)
        mem->now[i] = 0.0;          /* none */
}

static void memories_advance(Memories *mem)
{
    for (long i = 0; i < MEMORY_SIZE; i++)
        mem->now[i] = mem->after[i];
}

/* simulate.simulate_open_loop of a compiled law */
int reference_open_loop(RefCtx *c)
{
    long n = c->n;
    double s[MAX_GIMBALS], u[MAX_GIMBALS], k1[MAX_GIMBALS], k2[MAX_GIMBALS], k3[MAX_GIMBALS], k4[MAX_GIMBALS];
    double m, d, h[3], J[3 * MAX_GIMBALS], hdot[3], dt = c->dt;
    Memories mem;
    if (n > MAX_GIMBALS || n < 3)
        return DECLINED;
    c->rows = 0;
    memories_start(&mem);
    for (long i = 0; i < n; i++)
        s[i] = c->y[i];
    for (long k = 0; k < c->nsteps; k++) {
        double t = k * dt;
        const double *tau = c->torque + 9 * k;
        if (k % c->every == 0 && reference_record(c, t, s, tau, mem.now) != OK)
            return DECLINED;
        if (reference_rate(c, s, tau, t, mem.now, mem.after, k1, &m, &d, h, J, hdot) != OK)
            return DECLINED;
        rk4_stage(u, s, 0.5 * dt, k1, n);
        if (reference_rate(c, u, tau + 3, t + 0.5 * dt, mem.now, mem.scratch, k2, &m, &d, h, J, hdot) != OK)
            return DECLINED;
        rk4_stage(u, s, 0.5 * dt, k2, n);
        if (reference_rate(c, u, tau + 3, t + 0.5 * dt, mem.now, mem.scratch, k3, &m, &d, h, J, hdot) != OK)
            return DECLINED;
        rk4_stage(u, s, dt, k3, n);
        if (reference_rate(c, u, tau + 6, t + dt, mem.now, mem.scratch, k4, &m, &d, h, J, hdot) != OK)
            return DECLINED;
        rk4_combine(s, n, dt, k1, k2, k3, k4);
        memories_advance(&mem);
    }
    if (reference_record(c, c->nsteps * dt, s, c->torque + 9 * c->nsteps, mem.now) != OK)
        return DECLINED;
    for (long i = 0; i < n; i++)
        c->y[i] = s[i];
    return OK;
}

/* the request of the Lyapunov law at state y, with the error quaternion: simulate_closed_loop's parts */
static void closed_loop_request(const RefCtx *c, const double *y, double *qe, double *tau)
{
    lyapunov_law(c->q_target, y + c->n, y + c->n + 4, c->k, c->K, qe, tau);
}

/* simulate_closed_loop's f: (sigma_dot, beta_dot, omega_dot), spacecraft.rigid_body_rhs without an
 * external torque */
static int closed_loop_rhs(const RefCtx *c, double t, const double *y, const double *memory, double *memory_out,
                           double *out)
{
    long n = c->n;
    const double *beta = y + n, *w = y + n + 4;
    double qe[4], tau[3], m, d, h[3], J[3 * MAX_GIMBALS], hdot[3], Hb[3], cross[3], rhs[3];
    closed_loop_request(c, y, qe, tau);
    if (reference_rate(c, y, tau, t, memory, memory_out, out, &m, &d, h, J, hdot) != OK)
        return DECLINED;
    beta_dot(beta[0], beta[1], beta[2], beta[3], w[0], w[1], w[2], out + n);
    for (int r = 0; r < 3; r++)         /* spacecraft.omega_dot */
        Hb[r] = py_dot(c->inertia + 3 * r, 1, w, 1, 3) + h[r];
    cross[0] = w[1] * Hb[2] - w[2] * Hb[1];
    cross[1] = w[2] * Hb[0] - w[0] * Hb[2];
    cross[2] = w[0] * Hb[1] - w[1] * Hb[0];
    for (int i = 0; i < 3; i++)
        rhs[i] = -cross[i] - hdot[i];
    for (int r = 0; r < 3; r++)
        out[n + 4 + r] = py_dot(c->inertia_inv + 3 * r, 1, rhs, 1, 3);
    return OK;
}

/* simulate_closed_loop's record: the row of reference_record, and q, omega, V, att_error */
static int closed_loop_record(RefCtx *c, double t, const double *y, const double *memory)
{
    long n = c->n, r = c->rows;
    const double *beta = y + n, *w = y + n + 4;
    double qe[4], tau[3];
    closed_loop_request(c, y, qe, tau);
    if (reference_record(c, t, y, tau, memory) != OK)
        return DECLINED;
    for (int i = 0; i < 4; i++)
        c->q[r * 4 + i] = beta[i];
    for (int i = 0; i < 3; i++)
        c->omega[r * 3 + i] = w[i];
    lyapunov_and_angle(c->inertia, c->k, qe, w, c->V + r, c->att_error + r);
    return OK;
}

/* simulate.simulate_closed_loop of a compiled law, a fixed target and no external torque */
int reference_closed_loop(RefCtx *c)
{
    long n = c->n, size = c->n + 7;
    double y[MAX_GIMBALS + 7], u[MAX_GIMBALS + 7], k1[MAX_GIMBALS + 7], k2[MAX_GIMBALS + 7];
    double k3[MAX_GIMBALS + 7], k4[MAX_GIMBALS + 7], dt = c->dt;
    Memories mem;
    if (n > MAX_GIMBALS || n < 3 || c->inertia == NULL)
        return DECLINED;
    c->rows = 0;
    memories_start(&mem);
    for (long i = 0; i < size; i++)
        y[i] = c->y[i];
    for (long k = 0; k < c->nsteps; k++) {
        double t = k * dt, *b = y + n, norm4;
        if (k % c->every == 0 && closed_loop_record(c, t, y, mem.now) != OK)
            return DECLINED;
        if (closed_loop_rhs(c, t, y, mem.now, mem.after, k1) != OK)
            return DECLINED;
        rk4_stage(u, y, 0.5 * dt, k1, size);
        if (closed_loop_rhs(c, t + 0.5 * dt, u, mem.now, mem.scratch, k2) != OK)
            return DECLINED;
        rk4_stage(u, y, 0.5 * dt, k2, size);
        if (closed_loop_rhs(c, t + 0.5 * dt, u, mem.now, mem.scratch, k3) != OK)
            return DECLINED;
        rk4_stage(u, y, dt, k3, size);
        if (closed_loop_rhs(c, t + dt, u, mem.now, mem.scratch, k4) != OK)
            return DECLINED;
        rk4_combine(y, size, dt, k1, k2, k3, k4);
        norm4 = sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2] + b[3] * b[3]);
        for (int i = 0; i < 4; i++)
            b[i] = b[i] / norm4;
        memories_advance(&mem);
    }
    if (closed_loop_record(c, c->nsteps * dt, y, mem.now) != OK)
        return DECLINED;
    for (long i = 0; i < size; i++)
        c->y[i] = y[i];
    return OK;
}

/* ================================================================== result.csv's numbers (orchestrator)
 *
 * Not a slave's kernel: the text of result.csv's rows, which the orchestrator's recorder formats with
 * these when the run's FMUs ship them (orchestrator/recorder.py; Python's repr otherwise).  Each number
 * is written as Python's repr writes it: the shortest decimal that reads back as the same double (the
 * closest such one when several are as short), in repr's layout (fixed for decimal exponents -4 to 15
 * with ".0" on an integer, else d.ddde+XX; "inf", "-inf", "nan", "-0.0").  Digits come from glibc's
 * correctly rounded printf and are checked by its correctly rounded strtod, in a form no locale changes:
 * tests/orchestrator/test_output.py holds the text to repr's.  Kept apart from the kernels above, at the
 * end of the file, so that it merges with their changes.
 */
#include <float.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* the longest text of a double: -1.2345678901234567e-308 */
#define NUMBER_CHARS 24
#define NUMBER_CACHE 1024

/* the text of the numbers formatted last, by their bits (direct mapped): a value met again (a constant
 * input, a held input that was its source's output a row before) is copied, not formatted again */
typedef struct {
    uint64_t bits[NUMBER_CACHE];
    unsigned char len[NUMBER_CACHE];          /* 0: empty */
    char text[NUMBER_CACHE][NUMBER_CHARS];
} NumberCache;


/* the significant digits of |x| (finite, nonzero) rounded to p <= 17 of them, with the decimal exponent
 * of the first; trailing zeros stripped; returns how many digits */
static int decimal_digits(double x, int p, char *digits, int *exponent)
{
    char buf[40];
    snprintf(buf, sizeof buf, "%.*e", p - 1, fabs(x));       /* d.ddd...e+XX */
    int n = 0;
    const char *s = buf;
    for (; *s && *s != 'e'; s++)
        if (*s >= '0' && *s <= '9')           /* whatever the locale's decimal point */
            digits[n++] = *s;
    *exponent = atoi(s + 1);
    while (n > 1 && digits[n - 1] == '0')
        n--;
    return n;
}

/* digits (n of them, exponent e) rounded half up to p < n places, as decimal_digits gives them; returns
 * how many digits, or 0 where this rounding may differ from the rounding of x itself (a tail of exactly
 * 5 or 50 after the 17 digits of a rounded x: decimal_digits decides) */
static int rounded_digits(const char *from, int n, int e, int p, char *digits, int *exponent)
{
    if (n <= p) {
        memcpy(digits, from, (size_t)n);
        *exponent = e;
        return n;
    }
    /* from holds 17 digits at most; the tail beyond p, against half a unit of the p-th */
    int tail_first = from[p] - '0';
    int rest_zero = 1;
    for (int i = p + 1; i < n; i++)
        if (from[i] != '0')
            rest_zero = 0;
    if (tail_first == 5 && rest_zero)
        return 0;
    memcpy(digits, from, (size_t)p);
    int k = p;
    if (tail_first >= 5) {                     /* round up, carrying */
        int i = p - 1;
        while (i >= 0 && digits[i] == '9')
            digits[i--] = '0';
        if (i < 0) {
            digits[0] = '1';
            for (int j = 1; j < p; j++)
                digits[j] = '0';
            e++;
        } else {
            digits[i]++;
        }
    }
    while (k > 1 && digits[k - 1] == '0')
        k--;
    *exponent = e;
    return k;
}

/* "e" and the exponent e, with its sign always and two digits at least (repr's), or as few as it
 * takes (min_digits 1); returns its length */
static int exponent_text(int e, int min_digits, char *out)
{
    int k = 0;
    out[k++] = 'e';
    out[k++] = e < 0 ? '-' : '+';
    unsigned u = (unsigned)(e < 0 ? -e : e);
    char rev[8];
    int n = 0;
    do {
        rev[n++] = (char)('0' + u % 10);
        u /= 10;
    } while (u);
    while (n < min_digits)
        rev[n++] = '0';
    while (n)
        out[k++] = rev[--n];
    return k;
}

/* digits and exponent of x as text in repr's layout; returns its length */
static int layout(int negative, const char *digits, int n, int e, char *out)
{
    int k = 0;
    if (negative)
        out[k++] = '-';
    if (e >= -4 && e < 16) {
        if (e >= 0) {
            for (int i = 0; i <= e; i++)
                out[k++] = i < n ? digits[i] : '0';
            out[k++] = '.';
            if (n > e + 1)
                for (int i = e + 1; i < n; i++)
                    out[k++] = digits[i];
            else
                out[k++] = '0';
        } else {
            out[k++] = '0';
            out[k++] = '.';
            for (int i = 0; i < -e - 1; i++)
                out[k++] = '0';
            for (int i = 0; i < n; i++)
                out[k++] = digits[i];
        }
    } else {
        out[k++] = digits[0];
        if (n > 1) {
            out[k++] = '.';
            for (int i = 1; i < n; i++)
                out[k++] = digits[i];
        }
        k += exponent_text(e, 2, out + k);
    }
    return k;
}

/* whether digits (n, exponent e) read back as x (of sign negative); the text given to strtod has no
 * decimal point, so that the locale cannot change how it reads */
static int reads_back(int negative, const char *digits, int n, int e, double x)
{
    char buf[48];
    int k = 0;
    if (negative)
        buf[k++] = '-';
    memcpy(buf + k, digits, (size_t)n);
    k += n;
    k += exponent_text(e - (n - 1), 1, buf + k);
    buf[k] = '\0';
    return strtod(buf, NULL) == x;
}

/* x as repr writes it, into out (NUMBER_CHARS at least); returns its length: printf's digits, strtod's
 * check (number_text's path where its quicker one cannot decide) */
static int exact_number_text(double x, char *out)
{
    if (isnan(x)) {
        memcpy(out, "nan", 3);
        return 3;
    }
    int negative = signbit(x) != 0;
    if (isinf(x)) {
        memcpy(out, negative ? "-inf" : "inf", negative ? 4 : 3);
        return negative ? 4 : 3;
    }
    if (x == 0.0) {
        memcpy(out, negative ? "-0.0" : "0.0", negative ? 4 : 3);
        return negative ? 4 : 3;
    }
    char d17[20], d[20];
    int e17, e;
    if (fabs(x) < DBL_MIN) {        /* subnormal: fewer bits, so fewer digits may do; every length tried */
        for (int p = 1; p < 17; p++) {
            int n = decimal_digits(x, p, d, &e);
            if (reads_back(negative, d, n, e, x))
                return layout(negative, d, n, e, out);
        }
    }
    int n17 = decimal_digits(x, 17, d17, &e17);
    /* the shortest of 15, 16 and 17 digits that reads back: any decimal of at most 15 digits that reads
     * back is x rounded to 15 (so it is the shortest, its zeros stripped), one of 16 the closest such
     * (x rounded to 16; only next to a power of two, whose lower neighbour is nearer, may the one above
     * it read back instead), and x rounded to 17 always reads back */
    for (int p = 15; p <= 16; p++) {
        int n = rounded_digits(d17, n17, e17, p, d, &e);
        if (n == 0)
            n = decimal_digits(x, p, d, &e);
        if (reads_back(negative, d, n, e, x))
            return layout(negative, d, n, e, out);
    }
    {   /* a power of two: the 16 digits above x rounded to 16 may read back although those do not */
        int ex;
        double m = frexp(fabs(x), &ex);
        if (m == 0.5) {
            char up[20];
            int eu;
            int n = decimal_digits(x, 16, up, &eu);
            /* pad to 16 digits and add one unit of the 16th */
            for (int i = n; i < 16; i++)
                up[i] = '0';
            int i = 15;
            while (i >= 0 && up[i] == '9')
                up[i--] = '0';
            if (i < 0) {
                up[0] = '1';
                eu++;
            } else {
                up[i]++;
            }
            int nu = 16;
            while (nu > 1 && up[nu - 1] == '0')
                nu--;
            if (reads_back(negative, up, nu, eu, x))
                return layout(negative, up, nu, eu, out);
        }
    }
    return layout(negative, d17, n17, e17, out);
}

/* 10^k in long double (x87's 64-bit significand), k = -POW10_LOW ..., each read by strtold, so correctly
 * rounded: a relative error of 2^-64 at most */
#define POW10_LOW 360
#define POW10_COUNT 720
static long double pow10_table[POW10_COUNT];
static int pow10_ready = 0;

/* prepares the tables (once; call before formatting from more than one thread) and returns the size of a
 * NumberCache, the block cmgsim_format_rows is given */
long cmgsim_format_setup(void)
{
    if (!pow10_ready) {
        for (int k = 0; k < POW10_COUNT; k++) {
            char text[16];
            snprintf(text, sizeof text, "1e%d", k - POW10_LOW);
            pow10_table[k] = strtold(text, NULL);
        }
        pow10_ready = 1;
    }
    return (long)sizeof(NumberCache);
}

/* the decimal digits of d (no trailing zeros; d > 0) into digits; returns how many */
static int integer_digits(uint64_t d, char *digits)
{
    char rev[24];
    int n = 0;
    while (d % 10 == 0)
        d /= 10;
    while (d) {
        rev[n++] = (char)('0' + d % 10);
        d /= 10;
    }
    for (int i = 0; i < n; i++)
        digits[i] = rev[n - 1 - i];
    return n;
}

/* how decided a quantity is: DECIDED_BY units (of the 17th digit) from any boundary.  |x| 10^(16 - e) in
 * long double is within 2^-63 (relative) of the truth, 0.011 units at most: 0.03 is a margin for that
 * and for the roundings of the few operations after it */
#define DECIDED_BY 0.03L

/* digits of |x| rounded to p = 15, 16 or 17 from u = |x| 10^(16 - e) (17 - p digits to drop): 1 and the
 * rounded integer in *d, or 0 where u is too close to the midpoint to tell */
static int rounded_at(long double u, int drop, uint64_t *d)
{
    long double scale = drop == 2 ? 100.0L : drop == 1 ? 10.0L : 1.0L;
    long double v = u / scale;
    uint64_t f = (uint64_t)v;
    long double frac = v - (long double)f;
    if (fabsl(frac - 0.5L) * scale < DECIDED_BY)
        return 0;
    *d = f + (frac > 0.5L);
    return 1;
}

/* x as repr writes it (see exact_number_text) into out; returns its length.  Quickly, for a normal x: with
 * u = |x| 10^(16 - e) in long double, x rounded to 15, 16, 17 digits and whether it reads back (is
 * within half x's spacing of x, that spacing also scaled) are decided with a margin for u's error, and
 * exact_number_text decides what that margin leaves open (a few numbers in a hundred) */
static int number_text(double x, char *out)
{
    double ax = fabs(x);
    if (!(ax >= DBL_MIN && ax <= DBL_MAX) || !pow10_ready)
        return exact_number_text(x, out);
    int E;
    frexp(ax, &E);                                   /* ax = f 2^E, f in [0.5, 1) */
    int e = (int)floor((E - 1) * 0.30102999566398120);      /* log10(ax), or one less */
    long double u = (long double)ax * pow10_table[16 - e + POW10_LOW];
    if (u >= 1e17L) {
        e++;
        u = (long double)ax * pow10_table[16 - e + POW10_LOW];
    }
    if (u < 1e16L)
        return exact_number_text(x, out);
    /* half the spacing of the doubles around x, in u's units: above x, and below (half that at a power
     * of two); x's significand even: a decimal on the boundary reads back as x */
    long double half = ldexpl(pow10_table[16 - e + POW10_LOW], E - 54);
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    int power_of_two = (bits & 0xFFFFFFFFFFFFFull) == 0, even = (bits & 1) == 0;
    long double below = power_of_two ? half / 2 : half;
    char digits[24];
    for (int drop = 2; drop >= 1; drop--) {
        uint64_t d;
        if (!rounded_at(u, drop, &d))
            return exact_number_text(x, out);
        long double scale = drop == 2 ? 100.0L : 10.0L;
        long double delta = (long double)d * scale - u;    /* the candidate less x, in u's units */
        long double bound = delta < 0 ? below : half;
        long double distance = fabsl(delta);
        if (fabsl(distance - bound) < DECIDED_BY)
            return exact_number_text(x, out);
        if (distance < bound || (distance == bound && even)) {
            int ee = e;
            uint64_t top = drop == 2 ? 1000000000000000ull : 10000000000000000ull;
            if (d >= top) {                          /* 99..9.5 rounded up: one digit more, in front */
                d /= 10;
                ee++;
            }
            int n = integer_digits(d, digits);
            return layout(x < 0, digits, n, ee, out);
        }
        if (power_of_two)          /* the decimal above may read back where the nearest does not */
            return exact_number_text(x, out);
    }
    uint64_t d;
    if (!rounded_at(u, 0, &d))
        return exact_number_text(x, out);
    if (d >= 100000000000000000ull) {
        d /= 10;
        e++;
    }
    return layout(x < 0, digits, integer_digits(d, digits), e, out);
}

/* rows (nrows x ncols, row-major) as lines of result.csv: the columns listed (nchosen of them), comma
 * separated, each line ending in a newline, into out (capacity bytes: nrows x (nchosen x
 * (NUMBER_CHARS + 1)) always suffices).  cache: a zeroed block of cmgsim_format_setup() bytes, kept
 * from call to call.  Returns the bytes written, or -1 (nothing usable) if capacity is short. */
long cmgsim_format_rows(const double *rows, long nrows, long ncols, const long *chosen, long nchosen,
                        char *out, long capacity, NumberCache *cache)
{
    if (capacity < nrows * nchosen * (NUMBER_CHARS + 1))
        return -1;
    long k = 0;
    for (long r = 0; r < nrows; r++) {
        const double *row = rows + r * ncols;
        for (long j = 0; j < nchosen; j++) {
            double x = row[chosen[j]];
            uint64_t bits;
            memcpy(&bits, &x, sizeof bits);
            size_t slot = (size_t)((bits ^ (bits >> 29) ^ (bits >> 43)) * 0x9E3779B97F4A7C15ull >> 54) % NUMBER_CACHE;
            int len;
            if (cache->len[slot] && cache->bits[slot] == bits) {
                len = cache->len[slot];
            } else {
                len = number_text(x, cache->text[slot]);
                cache->bits[slot] = bits;
                cache->len[slot] = (unsigned char)len;
            }
            memcpy(out + k, cache->text[slot], (size_t)len);
            k += len;
            out[k++] = j + 1 < nchosen ? ',' : '\n';
        }
    }
    return k;
}

/* ================================================================== the envelope along a ray (orchestrator)
 *
 * Not a slave's kernel: cmgphysics.envelope's search for the envelope's distance t along a ray (its
 * _ray_point: the saturation surface and the faces first, every sign pattern where neither reaches the
 * convex hull's distance, which singularity.hull_radial_extent finds with scipy's Nelder-Mead), which the
 * orchestrator's scores ask for once per run and direction when the run's CmgArray FMU ships these
 * (fmus.kernels.EnvelopeKernels).  The operations are the Python's, row by row where it works on all the
 * starts at once (each row of its vectorized Newton depends on that row alone), in the same order; so are
 * numpy's np.unique (rows sorted by their key, the first of equal keys kept), np.sum (pairwise from eight
 * terms), np.remainder and scipy's Nelder-Mead step for step.  The start points, the axes of the polar
 * charts and both normal bases come from the Python (their numbers are its own).  Gives t, the singular
 * direction u there and whether it is a face; the gimbal angles stay the Python's (ray_point).
 */

#define ENV_ROOT_TOL 1e-11              /* envelope.ROOT_TOL */
#define ENV_CONVERGED 1e-14             /* envelope.CONVERGED */
#define ENV_COARSE_ITERATIONS 8         /* envelope.COARSE_ITERATIONS */
#define ENV_FINE_ITERATIONS 25          /* envelope.FINE_ITERATIONS */
#define ENV_CANDIDATE_TOL 0.05          /* envelope.CANDIDATE_TOL */
#define ENV_DEDUPLICATE 1e-5            /* envelope.DEDUPLICATE */
#define ENV_HULL_RTOL 1e-9              /* envelope.HULL_RTOL */
#define ENV_PARALLEL_TOL 1e-9           /* envelope.PARALLEL_TOL */
#define ENV_TWO_PI 6.283185307179586     /* 2 * math.pi */
#define ENV_MAX_UNITS 12                /* more units: 2^11 patterns of starts and more, left to the Python */
#define ENV_KEY (3 + ENV_MAX_UNITS)

typedef struct {
    long n;                         /* the working units */
    const double *w;                /* n: their wheels' momenta */
    const double *G;                /* n x 3: their gimbal axes */
    double d[3];                    /* the ray's unit direction (ray_point's d) */
    double offset[3];               /* the failed units' momentum (ray_point's shift) */
    long nsphere;
    const double *sphere;           /* nsphere x 3: the sphere's starts (_hemisphere) */
    long naxes;
    const double *axes;             /* naxes x 3: the polar charts' axes (_Polar.axes) */
    long npolar;
    const double *polar;            /* npolar x 3: their starts (r, a, index of the axis; _Polar.starts) */
    double E[6];                    /* set from d: e_1, e_2 normal to it (_normal_basis) */
    double hull_d[3], hull_e[6];    /* set from d: hull_radial_extent's d, e_1 and e_2 */
    double t;                       /* out: the distance along d */
    double u[3];                    /* out: the singular direction there */
    long face;                      /* out: u lies along a gimbal axis */
} RayCtx;

/* a . b over three components, as envelope._dot */
static double dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static double norm3(const double *a)
{
    return sqrt(dot3(a, a));
}

/* numpy's cross */
static void cross3(const double *a, const double *b, double *out)
{
    double c0 = a[1] * b[2] - a[2] * b[1], c1 = a[2] * b[0] - a[0] * b[2], c2 = a[0] * b[1] - a[1] * b[0];
    out[0] = c0;
    out[1] = c1;
    out[2] = c2;
}

/* x ** 2 as Python writes it (libm's pow; the compiler would make a literal pow(x, 2.0) x * x) */
static volatile double two = 2.0;
static double py_square(double x)
{
    return pow(x, two);
}

/* np.sum of n doubles (contiguous): in order below eight, else numpy's pairwise sum of one block */
static double np_sum(const double *a, long n)
{
    if (n < 8) {
        double s = -0.0;
        for (long i = 0; i < n; i++)
            s += a[i];
        return s;
    }
    double r[8];
    long i;
    for (i = 0; i < 8; i++)
        r[i] = a[i];
    for (i = 8; i < n - (n % 8); i += 8)
        for (long j = 0; j < 8; j++)
            r[j] += a[i + j];
    double s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for (; i < n; i++)
        s += a[i];
    return s;
}

/* np.maximum and np.minimum of two doubles (a NaN wins) */
static double np_maximum(double a, double b)
{
    return isnan(a) ? a : isnan(b) ? b : (a >= b ? a : b);
}

static double np_minimum(double a, double b)
{
    return isnan(a) ? a : isnan(b) ? b : (a <= b ? a : b);
}

/* np.remainder(a, b), b > 0 */
static double np_remainder(double a, double b)
{
    double mod = fmod(a, b);
    if (mod != 0.0) {
        if ((b < 0) != (mod < 0))
            mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

/* dp_i/du . v (envelope._dp) for unit i: (qv - p_i (p_i . qv)) / |q_i|, qv = v - (g_i . v) g_i */
static void env_dp(const double *p, double qn, const double *g, const double *v, double *out)
{
    double vg = v[0] * g[0] + v[1] * g[1] + v[2] * g[2], qv[3];
    for (int c = 0; c < 3; c++)
        qv[c] = v[c] - vg * g[c];
    double pq = dot3(p, qv);
    for (int c = 0; c < 3; c++)
        out[c] = (qv[c] - p[c] * pq) / qn;
}

/* offset + sum_i C_i x_i over n >= 1 terms (envelope._wsum, then the offset added), x: n x 3 */
static void env_wsum(long n, const double *C, const double *x, const double *offset, double *out)
{
    double s[3];
    for (int k = 0; k < 3; k++)
        s[k] = C[0] * x[k];
    for (long i = 1; i < n; i++)
        for (int k = 0; k < 3; k++)
            s[k] = s[k] + C[i] * x[3 * i + k];
    for (int k = 0; k < 3; k++)
        out[k] = offset ? offset[k] + s[k] : s[k];
}

/* one row of a chart: H(x), and with jac its derivatives along the chart's two coordinates (dH, 2 x 3)
 * and the sphere's tangents (T, 2 x 3); p (n x 3), qn (n) and U as the charts' evaluate returns them */
typedef struct {
    double H[3], dH[6], T[6], U[3], p[3 * ENV_MAX_UNITS], qn[ENV_MAX_UNITS];
} ChartPoint;

/* _Sphere.evaluate of one row */
static void sphere_evaluate(const RayCtx *c, const double *X, const double *C, int jac, ChartPoint *o)
{
    long n = c->n;
    double nx = norm3(X);
    for (int k = 0; k < 3; k++)
        o->U[k] = X[k] / nx;
    const double *U = o->U;
    for (long i = 0; i < n; i++) {
        const double *g = c->G + 3 * i;
        double ug = U[0] * g[0] + U[1] * g[1] + U[2] * g[2], q[3];
        for (int k = 0; k < 3; k++)
            q[k] = U[k] - ug * g[k];
        o->qn[i] = norm3(q);
        for (int k = 0; k < 3; k++)
            o->p[3 * i + k] = q[k] / o->qn[i];
    }
    env_wsum(n, C, o->p, c->offset, o->H);
    if (!jac)
        return;
    const double *sel = fabs(dot3(U, c->E)) < 0.9 ? c->E : c->E + 3;
    double *t1 = o->T, *t2 = o->T + 3;
    cross3(U, sel, t1);
    double n1 = norm3(t1);
    for (int k = 0; k < 3; k++)
        t1[k] = t1[k] / n1;
    cross3(U, t1, t2);
    double dp[3 * ENV_MAX_UNITS] = {0.0};
    for (int j = 0; j < 2; j++) {
        for (long i = 0; i < n; i++)
            env_dp(o->p + 3 * i, o->qn[i], c->G + 3 * i, o->T + 3 * j, dp + 3 * i);
        env_wsum(n, C, dp, NULL, o->dH + 3 * j);
    }
}

/* _Polar.evaluate of one row (r, a, index of the axis) */
static void polar_evaluate(const RayCtx *c, const double *X, const double *C, int jac, ChartPoint *o)
{
    long n = c->n;
    double r = X[0], a = X[1];
    const double *g = c->axes + 3 * (long)X[2];
    static const double ex[3] = {1.0, 0.0, 0.0}, ey[3] = {0.0, 1.0, 0.0};
    double e1[3], e2[3], m[3];
    cross3(g, fabs(g[0]) < 0.9 ? ex : ey, e1);
    double n1 = norm3(e1);
    for (int k = 0; k < 3; k++)
        e1[k] = e1[k] / n1;
    cross3(g, e1, e2);
    double ca = cos(a), sa = sin(a), cr = cos(r), sr = sin(r);
    for (int k = 0; k < 3; k++)
        m[k] = ca * e1[k] + sa * e2[k];
    for (int k = 0; k < 3; k++)
        o->U[k] = cr * g[k] + sr * m[k];
    const double *U = o->U;
    int grp[ENV_MAX_UNITS];
    for (long i = 0; i < n; i++) {
        const double *gi = c->G + 3 * i;
        double x[3];
        cross3(g, gi, x);
        grp[i] = norm3(x) < ENV_PARALLEL_TOL;
        double ug = U[0] * gi[0] + U[1] * gi[1] + U[2] * gi[2], q[3];
        for (int k = 0; k < 3; k++)
            q[k] = U[k] - ug * gi[k];
        o->qn[i] = grp[i] ? 1.0 : norm3(q);
        for (int k = 0; k < 3; k++)
            o->p[3 * i + k] = grp[i] ? m[k] : q[k] / o->qn[i];
    }
    env_wsum(n, C, o->p, c->offset, o->H);
    if (!jac)
        return;
    double dm[3], vr[3], va[3], Cg[ENV_MAX_UNITS], dp[3 * ENV_MAX_UNITS] = {0.0};
    for (int k = 0; k < 3; k++)
        dm[k] = -sa * e1[k] + ca * e2[k];
    for (long i = 0; i < n; i++)
        Cg[i] = grp[i] ? 0.0 : C[i];
    for (int k = 0; k < 3; k++) {
        vr[k] = -sr * g[k] + cr * m[k];
        va[k] = sr * dm[k];
    }
    for (long i = 0; i < n; i++)
        env_dp(o->p + 3 * i, o->qn[i], c->G + 3 * i, vr, dp + 3 * i);
    env_wsum(n, Cg, dp, NULL, o->dH);
    for (long i = 0; i < n; i++)
        env_dp(o->p + 3 * i, o->qn[i], c->G + 3 * i, va, dp + 3 * i);
    env_wsum(n, Cg, dp, NULL, o->dH + 3);
    double rest = C[0] - Cg[0];
    for (long i = 1; i < n; i++)
        rest = rest + (C[i] - Cg[i]);
    for (int k = 0; k < 3; k++)
        o->dH[3 + k] = o->dH[3 + k] + rest * dm[k];
}

typedef void (*ChartEvaluate)(const RayCtx *, const double *, const double *, int, ChartPoint *);

/* envelope._newton for one row: E . H(x) = 0, until the residual's components are both below tol */
static void env_newton(const RayCtx *c, ChartEvaluate evaluate, int sphere, double *X, const double *C,
                       int iterations, double tol)
{
    ChartPoint o;
    const double *e1 = c->E, *e2 = c->E + 3;
    for (int it = 0; it < iterations; it++) {
        evaluate(c, X, C, 1, &o);
        double F0 = dot3(o.H, e1), F1 = dot3(o.H, e2);
        if (!(fabs(F0) >= tol || fabs(F1) >= tol))
            break;
        double a = dot3(o.dH, e1), cc = dot3(o.dH, e2), b = dot3(o.dH + 3, e1), d = dot3(o.dH + 3, e2);
        double det = a * d - b * cc;
        if (fabs(det) < 1e-300)
            det = 1e-300;
        double dx0 = -(d * F0 - b * F1) / det, dx1 = -(-cc * F0 + a * F1) / det;
        double s = np_minimum(1.0, 0.3 / np_maximum(hypot(dx0, dx1), 1e-300));
        dx0 = dx0 * s;
        dx1 = dx1 * s;
        if (sphere) {
            for (int k = 0; k < 3; k++)
                X[k] = X[k] + dx0 * o.T[k] + dx1 * o.T[3 + k];
            double nx = norm3(X);
            for (int k = 0; k < 3; k++)
                X[k] = X[k] / nx;
        } else {
            X[0] = X[0] + dx0;
            X[1] = X[1] + dx1;
            X[2] = X[2] + 0.0;
        }
    }
}

/* the rows of a search, their keys (np.unique's) and their order */
typedef struct {
    double *X, *C, *key;
    long *order;
    long width;         /* the key's length: 3 + n */
} Rows;

/* rows compared as np.unique sorts them: key by key (a stable sort keeps equal keys in order) */
static int compare_rows(const Rows *R, long ia, long ib)
{
    const double *ka = R->key + ia * R->width, *kb = R->key + ib * R->width;
    for (long j = 0; j < R->width; j++) {
        if (ka[j] < kb[j])
            return -1;
        if (ka[j] > kb[j])
            return 1;
    }
    return 0;
}

/* R->order[0:count] sorted stably by key (a merge sort through tmp, count places) */
static void sort_rows(const Rows *R, long count, long *tmp)
{
    long *from = R->order, *to = tmp;
    for (long width = 1; width < count; width *= 2) {
        for (long lo = 0; lo < count; lo += 2 * width) {
            long mid = lo + width < count ? lo + width : count, hi = lo + 2 * width < count ? lo + 2 * width : count;
            long i = lo, j = mid, k = lo;
            while (i < mid && j < hi)
                to[k++] = compare_rows(R, from[j], from[i]) < 0 ? from[j++] : from[i++];
            while (i < mid)
                to[k++] = from[i++];
            while (j < hi)
                to[k++] = from[j++];
        }
        long *x = from;
        from = to;
        to = x;
    }
    if (from != R->order)
        memcpy(R->order, from, sizeof(long) * (size_t)count);
}

/* the best crossing of the ray with the surfaces of the patterns (npat x n, w applied) in one chart
 * (envelope._surface_crossings' loop body); updates *best (t, u) when it finds a larger t.  Returns
 * DECLINED if memory runs out. */
static int chart_crossings(const RayCtx *c, int sphere, const double *pats, long npat, int symmetric, double scale,
                           int *found, double *best_t, double *best_u)
{
    long n = c->n, ns = sphere ? c->nsphere : c->npolar;
    const double *starts = sphere ? c->sphere : c->polar;
    ChartEvaluate evaluate = sphere ? sphere_evaluate : polar_evaluate;
    long rows = npat * ns, width = 3 + n;
    Rows R = {malloc(sizeof(double) * 3 * rows), NULL, malloc(sizeof(double) * width * rows),
              malloc(sizeof(long) * rows), width};
    long *tmp = malloc(sizeof(long) * rows);
    if (!R.X || !R.key || !R.order || !tmp) {
        free(R.X);
        free(R.key);
        free(R.order);
        free(tmp);
        return DECLINED;
    }
    ChartPoint o;
    long kept = 0;
    for (long j = 0; j < npat; j++) {
        const double *C = pats + j * n;
        for (long s = 0; s < ns; s++) {
            long row = j * ns + s;
            double *X = R.X + 3 * row;
            for (int k = 0; k < 3; k++)
                X[k] = starts[3 * s + k];
            env_newton(c, evaluate, sphere, X, C, ENV_COARSE_ITERATIONS, 0.0);
            evaluate(c, X, C, 0, &o);
            double F0 = dot3(o.H, c->E), F1 = dot3(o.H, c->E + 3);
            if (!(sqrt(F0 * F0 + F1 * F1) < ENV_CANDIDATE_TOL * scale))
                continue;
            double *key = R.key + row * width;
            if (sphere) {
                for (int k = 0; k < 3; k++)
                    key[k] = nearbyint(X[k] / ENV_DEDUPLICATE);
            } else {
                key[0] = nearbyint(X[0] / ENV_DEDUPLICATE);
                key[1] = nearbyint(np_remainder(X[1], ENV_TWO_PI) / ENV_DEDUPLICATE);
                key[2] = X[2];
            }
            for (long i = 0; i < n; i++)
                key[3 + i] = C[i];
            R.order[kept++] = row;
        }
    }
    sort_rows(&R, kept, tmp);
    free(tmp);
    long best_k = -1;
    double bt = 0.0, bu[3] = {0.0, 0.0, 0.0};
    for (long k = 0; k < kept; k++) {
        long row = R.order[k];
        if (k > 0) {            /* the first of equal keys only */
            const double *ka = R.key + R.order[k - 1] * width, *kb = R.key + row * width;
            long j = 0;
            while (j < width && ka[j] == kb[j])
                j++;
            if (j == width)
                continue;
        }
        double *X = R.X + 3 * row;
        const double *C = pats + (row / ns) * n;
        env_newton(c, evaluate, sphere, X, C, ENV_FINE_ITERATIONS, ENV_CONVERGED * scale);
        evaluate(c, X, C, 0, &o);
        double F0 = dot3(o.H, c->E), F1 = dot3(o.H, c->E + 3);
        int ok = sqrt(F0 * F0 + F1 * F1) < ENV_ROOT_TOL * scale;
        for (long i = 0; i < n; i++)
            ok = ok && o.qn[i] > 1e-12;
        if (!ok)
            continue;
        double t = dot3(o.H, c->d);
        double sign = symmetric && t < 0 ? -1.0 : 1.0;
        t = t * sign;
        if (best_k < 0 || t > bt) {     /* np.argmax: the first largest */
            best_k = k;
            bt = t;
            for (int j = 0; j < 3; j++)
                bu[j] = sign * o.U[j];
        }
    }
    free(R.X);
    free(R.key);
    free(R.order);
    if (best_k >= 0 && (!*found || bt > *best_t)) {
        *found = 1;
        *best_t = bt;
        for (int j = 0; j < 3; j++)
            best_u[j] = bu[j];
    }
    return OK;
}

/* the sign patterns times w, rows of n: the one of ones alone (saturation), else those of
 * itertools.product((1.0, -1.0), repeat=n - lead), after a column of ones when lead */
static double *sign_patterns(const RayCtx *c, int saturation, int lead, long *count)
{
    long n = c->n, k = n - lead, rows = saturation ? 1 : 1L << k;
    double *pats = malloc(sizeof(double) * rows * n);
    if (!pats)
        return NULL;
    for (long r = 0; r < rows; r++)
        for (long i = 0; i < n; i++) {
            double s = saturation || i < lead ? 1.0 : ((r >> (k - 1 - (i - lead))) & 1 ? -1.0 : 1.0);
            pats[r * n + i] = s * c->w[i];
        }
    *count = rows;
    return pats;
}

/* envelope._surface_crossings */
static int surface_crossings(const RayCtx *c, double scale, int saturation_only, int *found, double *t, double *u)
{
    long count;
    int symmetric = !(c->offset[0] != 0.0 || c->offset[1] != 0.0 || c->offset[2] != 0.0);
    double *pats = sign_patterns(c, saturation_only, symmetric, &count);
    if (!pats)
        return DECLINED;
    int status = chart_crossings(c, 1, pats, count, symmetric, scale, found, t, u);
    if (status == OK && !saturation_only)
        status = chart_crossings(c, 0, pats, count, symmetric, scale, found, t, u);
    free(pats);
    return status;
}

/* envelope._face_crossings, its t and u */
static void face_crossings(const RayCtx *c, double scale, int *found, double *best_t, double *best_u)
{
    long n = c->n;
    int done[ENV_MAX_UNITS] = {0};
    for (long k = 0; k < n; k++) {
        if (done[k])
            continue;
        const double *g = c->G + 3 * k;
        long free_[ENV_MAX_UNITS], fixed[ENV_MAX_UNITS], nf = 0, nx = 0;
        for (long j = 0; j < n; j++) {
            double x[3];
            cross3(g, c->G + 3 * j, x);
            if (norm3(x) < ENV_PARALLEL_TOL) {
                done[j] = 1;
                free_[nf++] = j;
            } else {
                fixed[nx++] = j;
            }
        }
        double wf[ENV_MAX_UNITS], wmax = c->w[free_[0]];
        for (long j = 0; j < nf; j++) {
            wf[j] = c->w[free_[j]];
            if (wf[j] > wmax)
                wmax = wf[j];
        }
        double r_max = np_sum(wf, nf), r_min = 2.0 * wmax - r_max;
        if (!(r_min > 0.0))
            r_min = 0.0;
        double P[3 * ENV_MAX_UNITS];
        for (long j = 0; j < nx; j++) {
            const double *gj = c->G + 3 * fixed[j];
            double gg = gj[0] * g[0] + gj[1] * g[1] + gj[2] * g[2], q[3];
            for (int m = 0; m < 3; m++)
                q[m] = g[m] - gg * gj[m];
            double qn = norm3(q);
            for (int m = 0; m < 3; m++)
                P[3 * j + m] = q[m] / qn;
        }
        double gd = dot3(g, c->d);
        for (long r = 0; r < (1L << nx); r++) {
            double A[3];
            if (nx) {
                double Cj[ENV_MAX_UNITS];
                for (long j = 0; j < nx; j++)
                    Cj[j] = ((r >> (nx - 1 - j)) & 1 ? -1.0 : 1.0) * c->w[fixed[j]];
                env_wsum(nx, Cj, P, c->offset, A);
            } else {
                for (int m = 0; m < 3; m++)
                    A[m] = c->offset[m] + 0.0;
            }
            double gA = A[0] * g[0] + A[1] * g[1] + A[2] * g[2], t;
            if (fabs(gd) > 1e-12) {
                t = gA / gd;
            } else {            /* the ray lies in the faces' plane: only where that plane holds it */
                double ad = dot3(A, c->d), lateral[3];
                for (int m = 0; m < 3; m++)
                    lateral[m] = A[m] - ad * c->d[m];
                double disc = py_square(r_max) - dot3(lateral, lateral);
                if (!(fabs(gA) < ENV_ROOT_TOL * scale && disc >= 0))
                    continue;
                t = ad + sqrt(disc);
            }
            double f[3];
            for (int m = 0; m < 3; m++)
                f[m] = t * c->d[m] - A[m];
            double fn = norm3(f);
            if (r_min - ENV_ROOT_TOL * scale <= fn && fn <= r_max + ENV_ROOT_TOL * scale && (!*found || t > *best_t)) {
                *found = 1;
                *best_t = t;
                for (int m = 0; m < 3; m++)
                    best_u[m] = g[m];
            }
        }
    }
}

/* hull_radial_extent's ratio: (shift . u + envelope_extent(u)) / (u . d) at u = d + x0 e_1 + x1 e_2 */
static double hull_ratio_at(const RayCtx *c, const double *x)
{
    double u[3], sq[3];
    for (int k = 0; k < 3; k++)
        u[k] = c->hull_d[k] + x[0] * c->hull_e[k] + x[1] * c->hull_e[3 + k];
    for (int k = 0; k < 3; k++)
        sq[k] = u[k] * u[k];
    double norm = sqrt(py_sum(sq, 3));
    for (int k = 0; k < 3; k++)
        u[k] = u[k] / norm;
    /* singularity.envelope_extent: u normalized again, then sum_i w_i |g_i x u| */
    double v = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]), un[3], terms[ENV_MAX_UNITS];
    for (int k = 0; k < 3; k++)
        un[k] = u[k] / v;
    for (long i = 0; i < c->n; i++) {
        const double *g = c->G + 3 * i;
        terms[i] = c->w[i] * sqrt(py_square(g[1] * un[2] - g[2] * un[1]) + py_square(g[2] * un[0] - g[0] * un[2])
                                  + py_square(g[0] * un[1] - g[1] * un[0]));
    }
    double ext = py_sum(terms, c->n);
    double so[3] = {c->offset[0] * u[0], c->offset[1] * u[1], c->offset[2] * u[2]};
    double ud[3] = {u[0] * c->hull_d[0], u[1] * c->hull_d[1], u[2] * c->hull_d[2]};
    return (py_sum(so, 3) + ext) / py_sum(ud, 3);
}

/* sort the simplex by its values as np.argsort does for three (stably) */
static void sort_simplex(double sim[3][2], double *fsim)
{
    for (int i = 1; i < 3; i++)
        for (int j = i; j > 0 && fsim[j] < fsim[j - 1]; j--) {
            double f = fsim[j], x0 = sim[j][0], x1 = sim[j][1];
            fsim[j] = fsim[j - 1];
            sim[j][0] = sim[j - 1][0];
            sim[j][1] = sim[j - 1][1];
            fsim[j - 1] = f;
            sim[j - 1][0] = x0;
            sim[j - 1][1] = x1;
        }
}

/* singularity.hull_radial_extent: scipy's Nelder-Mead (xatol 1e-10, fatol 1e-12, its initial simplex,
 * 400 calls and iterations at most) on the ratio, and the smaller of its minimum and the ratio at d */
static double hull_distance(const RayCtx *c)
{
    const double xatol = 1e-10, fatol = 1e-12;
    const long maxfun = 400, maxiter = 400;
    double sim[3][2] = {{0.0, 0.0}, {0.2, 0.0}, {0.0, 0.2}}, fsim[3];
    long calls = 0, iterations = 1;
    for (int k = 0; k < 3; k++) {
        fsim[k] = hull_ratio_at(c, sim[k]);
        calls++;
    }
    double f_at_d = fsim[0];
    sort_simplex(sim, fsim);
#define CALL(x, f)                      \
    do {                                \
        if (calls >= maxfun)            \
            goto limit;                 \
        calls++;                        \
        f = hull_ratio_at(c, x);        \
    } while (0)
    while (calls < maxfun && iterations < maxiter) {
        double dmax = 0.0, fmax = 0.0;
        for (int j = 1; j < 3; j++)
            for (int k = 0; k < 2; k++)
                dmax = np_maximum(dmax, fabs(sim[j][k] - sim[0][k]));
        for (int j = 1; j < 3; j++)
            fmax = np_maximum(fmax, fabs(fsim[0] - fsim[j]));
        if (dmax <= xatol && fmax <= fatol)
            break;
        double xbar[2], xr[2], fxr;
        for (int k = 0; k < 2; k++)
            xbar[k] = (sim[0][k] + sim[1][k]) / 2;
        for (int k = 0; k < 2; k++)
            xr[k] = 2 * xbar[k] - 1 * sim[2][k];
        CALL(xr, fxr);
        int doshrink = 0;
        if (fxr < fsim[0]) {
            double xe[2], fxe;
            for (int k = 0; k < 2; k++)
                xe[k] = 3 * xbar[k] - 2 * sim[2][k];
            CALL(xe, fxe);
            if (fxe < fxr) {
                sim[2][0] = xe[0], sim[2][1] = xe[1], fsim[2] = fxe;
            } else {
                sim[2][0] = xr[0], sim[2][1] = xr[1], fsim[2] = fxr;
            }
        } else if (fxr < fsim[1]) {
            sim[2][0] = xr[0], sim[2][1] = xr[1], fsim[2] = fxr;
        } else {
            if (fxr < fsim[2]) {
                double xc[2], fxc;
                for (int k = 0; k < 2; k++)
                    xc[k] = 1.5 * xbar[k] - 0.5 * sim[2][k];
                CALL(xc, fxc);
                if (fxc <= fxr) {
                    sim[2][0] = xc[0], sim[2][1] = xc[1], fsim[2] = fxc;
                } else {
                    doshrink = 1;
                }
            } else {
                double xcc[2], fxcc;
                for (int k = 0; k < 2; k++)
                    xcc[k] = (1 - 0.5) * xbar[k] + 0.5 * sim[2][k];
                CALL(xcc, fxcc);
                if (fxcc < fsim[2]) {
                    sim[2][0] = xcc[0], sim[2][1] = xcc[1], fsim[2] = fxcc;
                } else {
                    doshrink = 1;
                }
            }
            if (doshrink)
                for (int j = 1; j < 3; j++) {
                    for (int k = 0; k < 2; k++)
                        sim[j][k] = sim[0][k] + 0.5 * (sim[j][k] - sim[0][k]);
                    CALL(sim[j], fsim[j]);
                }
        }
        iterations++;
    limit:
        sort_simplex(sim, fsim);
    }
#undef CALL
    double fval = fsim[0];
    for (int j = 1; j < 3; j++)
        fval = np_minimum(fval, fsim[j]);
    return f_at_d < fval ? f_at_d : fval;
}

/* e_1 = d x x (or y, where d is near x) over its norm, e_2 = d x e_1 (envelope._normal_basis, and
 * singularity.hull_radial_extent's, after d over its norm) */
static void normal_basis(const double *d, double *E)
{
    static const double ex[3] = {1.0, 0.0, 0.0}, ey[3] = {0.0, 1.0, 0.0};
    cross3(d, fabs(d[0]) < 0.9 ? ex : ey, E);
    double n1 = norm3(E);
    for (int k = 0; k < 3; k++)
        E[k] = E[k] / n1;
    cross3(d, E, E + 3);
}

/* envelope._ray_point's t (and u, face): OK, or DECLINED where the ray meets nothing (the Python then
 * says so), memory runs out or the array has more units than ENV_MAX_UNITS */
int envelope_ray(RayCtx *c)
{
    long n = c->n;
    if (n < 1 || n > ENV_MAX_UNITS)
        return DECLINED;
    normal_basis(c->d, c->E);
    double dn = norm3(c->d);
    for (int k = 0; k < 3; k++)
        c->hull_d[k] = c->d[k] / dn;
    normal_basis(c->hull_d, c->hull_e);
    double scale = np_sum(c->w, n), t_sat = 0.0, t_face = 0.0, u_sat[3], u_face[3];
    int sat = 0, face = 0;
    if (surface_crossings(c, scale, 1, &sat, &t_sat, u_sat) != OK)
        return DECLINED;
    face_crossings(c, scale, &face, &t_face, u_face);
    /* max over [saturation, face, every pattern]: the first of the largest */
    int any = sat || face;
    double t = 0.0, u[3] = {0.0, 0.0, 0.0};
    long is_face = 0;
    if (sat) {
        t = t_sat;
        memcpy(u, u_sat, sizeof u);
    }
    if (face && (!sat || t_face > t)) {
        t = t_face;
        memcpy(u, u_face, sizeof u);
        is_face = 1;
    }
    if (!any || t < (1.0 - ENV_HULL_RTOL) * hull_distance(c)) {
        int all = 0;
        double t_all = 0.0, u_all[3];
        if (surface_crossings(c, scale, 0, &all, &t_all, u_all) != OK)
            return DECLINED;
        if (all && (!any || t_all > t)) {
            t = t_all;
            memcpy(u, u_all, sizeof u);
            is_face = 0;
            any = 1;
        }
    }
    if (!any)
        return DECLINED;
    c->t = t;
    memcpy(c->u, u, sizeof u);
    c->face = is_face;
    return OK;
}

/* ------------------------------------------------------------------ the library's layout (after every structure) */

/* the sizes of the structures fmus/kernels.py declares, in its order (_LAYOUT): a library whose sizes
 * differ from the declarations is not used */
void cmgsim_kernels_layout(long *sizes, long count)
{
    const long mine[] = {(long)sizeof(ArrayCtx), (long)sizeof(SpacecraftCtx), (long)sizeof(Law),
                         (long)sizeof(SteerCtx), (long)sizeof(RefCtx), (long)sizeof(RayCtx)};
    for (long i = 0; i < count; i++)
        sizes[i] = i < (long)(sizeof(mine) / sizeof(mine[0])) ? mine[i] : -1;
}
