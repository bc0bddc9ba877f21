/*
 * Compiled dynamics kernels of backhoe_dob: a serial chain of revolute joints.
 *
 * Why C and not numba (measured, see docs/kernels.md and bench/bench_kernels.py): the
 * objects of the suite call one small kernel per update from Python, so the call itself is
 * what costs.  A CPython extension call with a few buffer arguments costs ~0.1-0.3 us where
 * a numba dispatch costs ~0.5 us plus ~0.15 us per array; the extension imports in about a
 * millisecond (numba: ~0.5 s import, 1-4 s to load a kernel set from its cache, a minute to
 * compile it cold, ~200 MB installed, and an import error where no cache can be written).
 * It builds with the C compiler any Python or colcon build has, at install time.
 *
 * Every model parameter comes from Pinocchio (backhoe_dob/core/model/kernels.py packs a chain
 * from a pinocchio.Model: joint placements, axes, inertias, armature, tip frame, gravity,
 * locked joints already folded in by Pinocchio's reduced model), and every model checks
 * these kernels against Pinocchio when it is built.  Pinocchio stays the source of truth.
 *
 * Conventions.  World-frame spatial algebra at the world origin (Featherstone's "world
 * coordinates" RNEA/CRBA), 6-vectors ordered [linear; angular] as Pinocchio's.  Motion
 * vector m = (mu, eta), force f = (fl, fa); body inertia at the origin given by its mass m,
 * first moment h = m c and rotational inertia about the origin I_O = I_c + m(|c|^2 1 - c c^T).
 *
 * Parameter and state blocks are flat float64 arrays (numpy) laid out as the structs below;
 * LAYOUT (exported) gives every field's offset and length so Python can read and write
 * state fields through views.  No function here allocates, and all of them are reentrant.
 *
 * Compiled with -ffp-contract=off: the fused offline loop (run) and the objects called one
 * by one from the nodes run the very same functions, and forbidding FMA contraction keeps
 * an inlined copy bit-for-bit equal to a called one.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <limits.h>
#include <stdint.h>
#include <string.h>

#ifndef KERNELS_SOURCE_HASH  /* setup.py defines it: sha256 of this file, 16 hex digits */
#define KERNELS_SOURCE_HASH ""
#endif

#define MAXN 8   /* joints */
#define MAXG 64  /* ground profile points */

/* ---------------------------------------------------------------------------------- */
/* parameter and state blocks                                                          */
/* ---------------------------------------------------------------------------------- */
typedef struct {
    double n;                 /* number of joints */
    double Rp[MAXN][9];       /* joint placement in the parent joint's frame: rotation */
    double pp[MAXN][3];       /*   and translation */
    double u[MAXN][3];        /* unit joint axis in the joint frame */
    double mass[MAXN];        /* link mass */
    double lever[MAXN][3];    /* centre of mass in the joint frame */
    double Icom[MAXN][9];     /* rotational inertia about the centre of mass, joint frame */
    double armature[MAXN];    /* added to the diagonal of M, as Pinocchio does */
    double tip_parent;        /* joint (0-based) carrying the tip frame */
    double tipR[9];           /* tip placement in that joint's frame */
    double tipp[3];
    double g[3];              /* gravity acceleration in the world frame */
} Chain;

typedef struct {
    double c0, c_cut, c_fill, cb, sb, fade_depth, v_eps, width, bucket_volume;
    double ng;                /* ground points */
    double gx[MAXG], gz[MAXG], slope[MAXG];
} Soil;

/* the retained soil as a body on the bucket (backhoe_dob/core/model/soil.py, PayloadParams) */
typedef struct {
    double density;           /* kg per m^3 of v_d; 0: no payload (the paper's planar dig) */
    double link;              /* joint (0-based) whose link carries it: the bucket's */
    double lever[3];          /* its centre in that joint's frame [m] */
    double Iunit[9];          /* rotational inertia per kg about the centre, joint frame */
    double phi_w[MAXN];       /* bucket angle phi = sum phi_w[i] q[i] */
    double s_hold, s_empty;   /* sin of the opening elevations holding all / none of v_b */
} Payload;

typedef struct {
    Chain chain;
    Soil soil;
    double dt;
    double rk4;               /* 1: classic RK4, 0: semi-implicit Euler */
    double swing;             /* index of the swing joint, -1: none */
    Payload payload;
} PlantP;

typedef struct {
    double q[MAXN], v[MAXN], v_d, tau[MAXN];
    double held;
    double load_valid;        /* the load below is the one at the current state */
    double tau_dis[MAXN], F[3], fill;
    double tau_pay[MAXN];     /* torque the payload takes at the current state (valid with
                                 load_valid): the true disturbance is tau_dis + tau_pay */
    double dug, dumped;       /* soil volume swept in and fallen out so far [m^3] */
} PlantS;

typedef struct {
    Chain chain;
    double k0[MAXN];
    double paper;             /* 1: the paper's form, Mdot v omitted */
} ObsP;

typedef struct {
    double started;
    double dt_ns;             /* step of the last update, 0 before the first */
    double kappa[MAXN], dt_kappa[MAXN], z[MAXN], p[MAXN], beta[MAXN], hat[MAXN];
} ObsS;

typedef struct {
    Chain chain;
    double kp[MAXN], kd[MAXN], lim[MAXN];
    double use_dob;
} CtrlP;

/* running sums of a run, for sweeps that keep no time series */
typedef struct {
    double steps;
    double sq_pos[MAXN];      /* sum (q_d - q)^2, measured q */
    double sq_dis[MAXN];      /* sum (tau_dis - tau_hat)^2 */
    double max_dis[MAXN];     /* max |tau_dis| */
    double sq_tau[MAXN];      /* sum tau^2 */
    double max_tau[MAXN];     /* max |tau| */
    double saturated[MAXN];   /* steps with the command saturated */
    double sq_pos_true[MAXN]; /* sum (q_d - q_true)^2 */
} Sums;

/*
 * Checked copies of the parameter blocks.  The kernels never read a caller's parameter
 * block: each call copies it into one of these (a few kB), checks every index and count in
 * it as a double (an integer in range, so NaN, inf and 1e300 are refused before any cast)
 * and passes the checked ints down.  A block changed after the check (by user code that a
 * conversion of another argument runs, or by another thread while run has released the
 * GIL) cannot matter: the kernels only see the copy.  State blocks hold no index and are
 * used in place (Python reads them through views).
 */
typedef struct { Chain c; int n, tip; } ChainK;
typedef struct { PlantP p; int n, tip, swing, link, ng; } PlantK;
typedef struct { ObsP p; int n; } ObsK;
typedef struct { CtrlP p; int n; } CtrlK;

/* ---------------------------------------------------------------------------------- */
/* small linear algebra (3-vectors, row-major 3x3, spatial 6-vectors)                  */
/* ---------------------------------------------------------------------------------- */
static inline void cross3(const double *a, const double *b, double *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static inline double dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static inline void mat3_vec(const double *A, const double *x, double *y)
{
    y[0] = A[0] * x[0] + A[1] * x[1] + A[2] * x[2];
    y[1] = A[3] * x[0] + A[4] * x[1] + A[5] * x[2];
    y[2] = A[6] * x[0] + A[7] * x[1] + A[8] * x[2];
}

static inline void mat3_mul(const double *A, const double *B, double *C)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

/* Rodrigues: rotation by q about the unit axis u */
static inline void axis_rotation(const double *u, double q, double *R)
{
    double s = sin(q), c = cos(q), t = 1.0 - c;
    double x = u[0], y = u[1], z = u[2];
    R[0] = c + t * x * x;     R[1] = t * x * y - s * z; R[2] = t * x * z + s * y;
    R[3] = t * x * y + s * z; R[4] = c + t * y * y;     R[5] = t * y * z - s * x;
    R[6] = t * x * z - s * y; R[7] = t * y * z + s * x; R[8] = c + t * z * z;
}

/* motion x motion: (w x mu + nu x eta, w x eta), v = (nu, w) */
static inline void crm(const double *v, const double *m, double *o)
{
    double a[3], b[3];
    cross3(v + 3, m, a);
    cross3(v, m + 3, b);
    o[0] = a[0] + b[0]; o[1] = a[1] + b[1]; o[2] = a[2] + b[2];
    cross3(v + 3, m + 3, o + 3);
}

/* motion x force: (w x fl, w x fa + nu x fl) */
static inline void crf(const double *v, const double *f, double *o)
{
    double a[3], b[3];
    cross3(v + 3, f, o);
    cross3(v + 3, f + 3, a);
    cross3(v, f, b);
    o[3] = a[0] + b[0]; o[4] = a[1] + b[1]; o[5] = a[2] + b[2];
}

/* spatial inertia (m, h, I_O) times motion (nu, w): (m nu - h x w, h x nu + I_O w) */
static inline void inertia_apply(double m, const double *h, const double *I, const double *v,
                                 double *f)
{
    double a[3], b[3];
    cross3(h, v + 3, a);
    f[0] = m * v[0] - a[0]; f[1] = m * v[1] - a[1]; f[2] = m * v[2] - a[2];
    cross3(h, v, b);
    mat3_vec(I, v + 3, a);
    f[3] = b[0] + a[0]; f[4] = b[1] + a[1]; f[5] = b[2] + a[2];
}

static inline double dot6(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5];
}

/* ---------------------------------------------------------------------------------- */
/* kinematics and dynamics of the chain                                                */
/* ---------------------------------------------------------------------------------- */
typedef struct {
    int n;
    double R[MAXN][9], p[MAXN][3];  /* world placement of each joint frame */
    double S[MAXN][6];              /* joint motion subspace, world frame at the origin */
    double m[MAXN], h[MAXN][3], I[MAXN][9];  /* body inertia at the world origin */
} Kin;

/* n: the chain's checked joint count */
static void fk(const Chain *ch, int n, const double *q, Kin *k)
{
    double Rprev[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, pprev[3] = {0, 0, 0};
    k->n = n;
    for (int i = 0; i < n; i++) {
        double Rj[9], t[3], a[3], Rq[9], c[3];
        double *R = k->R[i], *p = k->p[i], *S = k->S[i], *I = k->I[i];
        mat3_mul(Rprev, ch->Rp[i], Rj);
        mat3_vec(Rprev, ch->pp[i], t);
        p[0] = pprev[0] + t[0]; p[1] = pprev[1] + t[1]; p[2] = pprev[2] + t[2];
        mat3_vec(Rj, ch->u[i], a);
        axis_rotation(ch->u[i], q[i], Rq);
        mat3_mul(Rj, Rq, R);
        cross3(p, a, S);  /* linear part at the origin: -a x p = p x a */
        S[3] = a[0]; S[4] = a[1]; S[5] = a[2];
        double m = ch->mass[i];
        mat3_vec(R, ch->lever[i], t);
        c[0] = p[0] + t[0]; c[1] = p[1] + t[1]; c[2] = p[2] + t[2];
        k->m[i] = m;
        k->h[i][0] = m * c[0]; k->h[i][1] = m * c[1]; k->h[i][2] = m * c[2];
        /* I_O = R Icom R^T + m (|c|^2 1 - c c^T) */
        double RI[9];
        mat3_mul(R, ch->Icom[i], RI);
        double cc = dot3(c, c);
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++) {
                double v = RI[3 * r] * R[3 * s] + RI[3 * r + 1] * R[3 * s + 1]
                           + RI[3 * r + 2] * R[3 * s + 2];
                I[3 * r + s] = v + m * ((r == s ? cc : 0.0) - c[r] * c[s]);
            }
        memcpy(Rprev, R, sizeof Rprev);
        memcpy(pprev, p, sizeof pprev);
    }
}

/* RNEA: tau = M a + C v + G (gravity != 0), from the kinematics at q; v, a may be NULL */
static void rnea_kin(const Chain *ch, const Kin *k, const double *v, const double *a,
                     int gravity, double *tau)
{
    int n = k->n;
    double F[MAXN][6], vel[6] = {0}, acc[6] = {0};
    if (gravity) {
        acc[0] = -ch->g[0]; acc[1] = -ch->g[1]; acc[2] = -ch->g[2];
    }
    for (int i = 0; i < n; i++) {
        const double *S = k->S[i];
        double qd = v ? v[i] : 0.0, qdd = a ? a[i] : 0.0, vJ[6], c[6], f1[6], f2[6], hv[6];
        for (int r = 0; r < 6; r++) {
            vJ[r] = S[r] * qd;
            vel[r] += vJ[r];
        }
        crm(vel, vJ, c);
        for (int r = 0; r < 6; r++)
            acc[r] += S[r] * qdd + c[r];
        inertia_apply(k->m[i], k->h[i], k->I[i], acc, f1);
        inertia_apply(k->m[i], k->h[i], k->I[i], vel, hv);
        crf(vel, hv, f2);
        for (int r = 0; r < 6; r++)
            F[i][r] = f1[r] + f2[r];
    }
    for (int i = n - 1; i >= 0; i--) {
        tau[i] = dot6(k->S[i], F[i]) + ch->armature[i] * (a ? a[i] : 0.0);
        if (i > 0)
            for (int r = 0; r < 6; r++)
                F[i - 1][r] += F[i][r];
    }
}

/* composite inertias of the subtrees i..n-1 */
static void composite(const Kin *k, double *cm, double (*ch)[3], double (*cI)[9])
{
    int n = k->n;
    for (int i = n - 1; i >= 0; i--) {
        cm[i] = k->m[i];
        memcpy(ch[i], k->h[i], sizeof ch[i]);
        memcpy(cI[i], k->I[i], sizeof cI[i]);
        if (i < n - 1) {
            cm[i] += cm[i + 1];
            for (int r = 0; r < 3; r++) ch[i][r] += ch[i + 1][r];
            for (int r = 0; r < 9; r++) cI[i][r] += cI[i + 1][r];
        }
    }
}

/* CRBA: M (n x n, row-major) = S_i . (Ic_max(i,j) S_j), plus the armature */
static void crba_kin(const Chain *ch, const Kin *k, double *M)
{
    int n = k->n;
    double cm[MAXN], chh[MAXN][3], cI[MAXN][9];
    composite(k, cm, chh, cI);
    for (int j = 0; j < n; j++) {
        double f[6];
        inertia_apply(cm[j], chh[j], cI[j], k->S[j], f);
        for (int i = 0; i <= j; i++)
            M[i * n + j] = M[j * n + i] = dot6(k->S[i], f);
        M[j * n + j] += ch->armature[j];
    }
}

/* Cholesky factor in place and solve M x = b (b overwritten); -1 when not positive */
static int chol_solve(int n, double *M, double *b)
{
    for (int j = 0; j < n; j++) {
        double d = M[j * n + j];
        for (int k = 0; k < j; k++)
            d -= M[j * n + k] * M[j * n + k];
        if (!(d > 0.0))
            return -1;
        d = sqrt(d);
        M[j * n + j] = d;
        for (int i = j + 1; i < n; i++) {
            double s = M[i * n + j];
            for (int k = 0; k < j; k++)
                s -= M[i * n + k] * M[j * n + k];
            M[i * n + j] = s / d;
        }
    }
    for (int i = 0; i < n; i++) {
        double s = b[i];
        for (int k = 0; k < i; k++)
            s -= M[i * n + k] * b[k];
        b[i] = s / M[i * n + i];
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (int k = i + 1; k < n; k++)
            s -= M[k * n + i] * b[k];
        b[i] = s / M[i * n + i];
    }
    return 0;
}

/* forward dynamics: a = M^-1 (tau - N), N by RNEA at a = 0 */
static int fd_kin(const Chain *ch, const Kin *k, const double *v, const double *tau, double *a)
{
    int n = k->n;
    double N[MAXN], M[MAXN * MAXN];
    rnea_kin(ch, k, v, NULL, 1, N);
    for (int i = 0; i < n; i++)
        a[i] = tau[i] - N[i];
    crba_kin(ch, k, M);
    return chol_solve(n, M, a);
}

/* subtree momenta h_i = sum_{k>=i} I_k vel_k, joint velocities vel_i */
static void momenta(const Kin *k, const double *v, double (*vel)[6], double (*hm)[6])
{
    int n = k->n;
    double acc[6] = {0};
    for (int i = 0; i < n; i++) {
        for (int r = 0; r < 6; r++) {
            acc[r] += k->S[i][r] * v[i];
            vel[i][r] = acc[r];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        inertia_apply(k->m[i], k->h[i], k->I[i], vel[i], hm[i]);
        if (i < n - 1)
            for (int r = 0; r < 6; r++)
                hm[i][r] += hm[i + 1][r];
    }
}

/*
 * Observer terms: momentum p = M v and beta = G - C^T v (momentum form) or beta = N
 * (paper form).  With h_i the subtree momenta, p_i = S_i . h_i, and since
 * (Mdot v)_i = (vel_{i-1} x S_i) . h_i + (C v)_i,
 *     (C^T v)_i = (Mdot v - C v)_i = (vel_{i-1} x S_i) . h_i
 * (C the Christoffel-consistent Coriolis matrix, Mdot = C + C^T): O(n), no matrix.
 */
static void obs_terms(const Chain *ch, const Kin *k, int paper, const double *v, double *p,
                      double *beta)
{
    int n = k->n;
    double vel[MAXN][6], hm[MAXN][6];
    momenta(k, v, vel, hm);
    for (int i = 0; i < n; i++)
        p[i] = dot6(k->S[i], hm[i]) + ch->armature[i] * v[i];
    if (paper) {
        rnea_kin(ch, k, v, NULL, 1, beta);
        return;
    }
    double G[MAXN];
    rnea_kin(ch, k, NULL, NULL, 1, G);
    for (int i = 0; i < n; i++) {
        double ctv = 0.0;
        if (i > 0) {
            double dS[6];
            crm(vel[i - 1], k->S[i], dS);
            ctv = dot6(dS, hm[i]);
        }
        beta[i] = G[i] - ctv;
    }
}

/*
 * Coriolis matrix, Christoffel-consistent (the one Pinocchio's computeCoriolisMatrix
 * returns): C = (Mdot + P - P^T) / 2 with P = d(M v)/dq at fixed v.
 *   dh_i/dq_j = S_j x* h_m - Ic_m (S_j x vel_j),  m = max(i, j)
 *   P_ij = [j < i] (S_j x S_i) . h_i + S_i . dh_i/dq_j
 *   Mdot_ij = (vel_i x S_i) . Ic_j S_j + S_i . Icdot_j S_j + S_i . Ic_j (vel_j x S_j), i <= j
 *   Icdot_j x = sum_{k>=j} vel_k x* (I_k x) - I_k (vel_k x x)
 */
static void coriolis_kin(const Kin *k, const double *v, double *C)
{
    int n = k->n;
    double vel[MAXN][6], hm[MAXN][6], cm[MAXN], chh[MAXN][3], cI[MAXN][9];
    double P[MAXN * MAXN], Md[MAXN * MAXN], SxV[MAXN][6];
    momenta(k, v, vel, hm);
    composite(k, cm, chh, cI);
    for (int j = 0; j < n; j++)
        crm(k->S[j], vel[j], SxV[j]);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            int m = i > j ? i : j;
            double a[6], b[6], val = 0.0;
            crf(k->S[j], hm[m], a);
            inertia_apply(cm[m], chh[m], cI[m], SxV[j], b);
            for (int r = 0; r < 6; r++)
                a[r] -= b[r];
            val = dot6(k->S[i], a);
            if (j < i) {
                double d[6];
                crm(k->S[j], k->S[i], d);
                val += dot6(d, hm[i]);
            }
            P[i * n + j] = val;
        }
    for (int j = 0; j < n; j++) {
        double IS[6], Id[6] = {0}, dSj[6], IdS[6];
        inertia_apply(cm[j], chh[j], cI[j], k->S[j], IS);
        for (int kk = j; kk < n; kk++) {
            double f[6], g[6], w[6], x[6];
            inertia_apply(k->m[kk], k->h[kk], k->I[kk], k->S[j], f);
            crf(vel[kk], f, g);
            crm(vel[kk], k->S[j], w);
            inertia_apply(k->m[kk], k->h[kk], k->I[kk], w, x);
            for (int r = 0; r < 6; r++)
                Id[r] += g[r] - x[r];
        }
        crm(vel[j], k->S[j], dSj);
        inertia_apply(cm[j], chh[j], cI[j], dSj, IdS);
        for (int i = 0; i <= j; i++) {
            double dSi[6];
            crm(vel[i], k->S[i], dSi);
            double val = dot6(dSi, IS) + dot6(k->S[i], Id) + dot6(k->S[i], IdS);
            Md[i * n + j] = Md[j * n + i] = val;
        }
    }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            C[i * n + j] = 0.5 * (Md[i * n + j] + P[i * n + j] - P[j * n + i]);
}

/* tip position (3) and linear Jacobian (3 x n, row-major, base-aligned axes); t: the
   checked tip joint */
static void tip_kin(const Chain *ch, int t, const Kin *k, double *pos, double *J, double *R)
{
    int n = k->n;
    double d[3];
    mat3_vec(k->R[t], ch->tipp, d);
    pos[0] = k->p[t][0] + d[0]; pos[1] = k->p[t][1] + d[1]; pos[2] = k->p[t][2] + d[2];
    if (R)
        mat3_mul(k->R[t], ch->tipR, R);
    if (!J)
        return;
    for (int j = 0; j < n; j++) {
        double col[3] = {0, 0, 0};
        if (j <= t) {
            double r[3] = {pos[0] - k->p[j][0], pos[1] - k->p[j][1], pos[2] - k->p[j][2]};
            cross3(k->S[j] + 3, r, col);
        }
        J[j] = col[0]; J[n + j] = col[1]; J[2 * n + j] = col[2];
    }
}

/* ---------------------------------------------------------------------------------- */
/* soil load, eqs. (2)-(5) (backhoe_dob/core/model/soil.py has the derivation)                */
/* ---------------------------------------------------------------------------------- */
/* ng: the checked number of ground points (1..MAXG) */
static double ground_height(const Soil *s, int ng, double x)
{
    if (x <= s->gx[0])
        return s->gz[0];
    if (x >= s->gx[ng - 1])
        return s->gz[ng - 1];
    int lo = 0, hi = ng;  /* bisect_right(gx, x) - 1 */
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (x < s->gx[mid]) hi = mid; else lo = mid + 1;
    }
    int i = lo > 0 ? lo - 1 : 0;  /* lo >= 1 here; kept in the table whatever gx holds */
    return s->gz[i] + s->slope[i] * (x - s->gx[i]);
}

static void load_at_depth(const Soil *s, double h, double xd, double zd, double vd,
                          double *Fx, double *Fz, double *fill)
{
    double r = h / s->fade_depth;
    double gate = r >= 1.0 ? 1.0 : r * r * (3.0 - 2.0 * r);
    double Fr = gate * (s->c_cut * h + s->c0 + s->c_fill * vd);
    double speed2 = xd * xd + zd * zd;
    double inv = 1.0 / sqrt(speed2 + s->v_eps * s->v_eps);
    double ux = xd * inv, uz = zd * inv;
    double sg = tanh(xd / s->v_eps);
    double nx = -sg * uz, nz = sg * ux;
    *Fx = Fr * (s->cb * ux + s->sb * nx);
    *Fz = Fr * (s->cb * uz + s->sb * nz);
    *fill = vd >= s->bucket_volume ? 0.0 : s->width * h * sqrt(speed2);
}

/* load at a state from its kinematics: tau_dis = J^T F_L; returns 0 out of the ground */
static int tip_load(const PlantK *P, const Kin *k, const double *q, const double *v,
                    double vd, double *tau_dis, double *F, double *fill)
{
    int n = k->n, sw = P->swing;
    double pos[3], J[3 * MAXN], ex = 1.0, ey = 0.0;
    if (sw >= 0) {
        ex = cos(q[sw]);
        ey = sin(q[sw]);
    }
    tip_kin(&P->p.chain, P->tip, k, pos, J, NULL);
    double x = pos[0] * ex + pos[1] * ey, z = pos[2];
    double h = ground_height(&P->p.soil, P->ng, x) - z;
    if (!(h > 0.0))
        return 0;
    double vx = 0, vy = 0, zd = 0;
    for (int j = 0; j < n; j++) {
        vx += J[j] * v[j];
        vy += J[n + j] * v[j];
        zd += J[2 * n + j] * v[j];
    }
    double xd = vx * ex + vy * ey, Fx, Fz;
    load_at_depth(&P->p.soil, h, xd, zd, vd, &Fx, &Fz, fill);
    for (int j = 0; j < n; j++)
        tau_dis[j] = Fx * (J[j] * ex + J[n + j] * ey) + Fz * J[2 * n + j];
    F[0] = Fx * ex; F[1] = Fx * ey; F[2] = Fz;
    return 1;
}

/* ---------------------------------------------------------------------------------- */
/* payload: the retained soil, a rigid body on the bucket link (docs/payload.md)         */
/* ---------------------------------------------------------------------------------- */
static double payload_mass(const PlantK *P, double vd)
{
    return (P->p.payload.density > 0.0 && vd > 0.0) ? P->p.payload.density * vd : 0.0;
}

/* the payload of mass m as a body at the world origin: h = m c, I_O (as fk's bodies) */
static void payload_body(const PlantK *P, const Kin *k, double m, double *h, double *I)
{
    const Payload *pl = &P->p.payload;
    int t = P->link;
    const double *R = k->R[t], *p = k->p[t];
    double d[3], c[3], Im[9], RI[9];
    mat3_vec(R, pl->lever, d);
    c[0] = p[0] + d[0]; c[1] = p[1] + d[1]; c[2] = p[2] + d[2];
    h[0] = m * c[0]; h[1] = m * c[1]; h[2] = m * c[2];
    for (int r = 0; r < 9; r++)
        Im[r] = m * pl->Iunit[r];
    mat3_mul(R, Im, RI);
    double cc = dot3(c, c);
    for (int r = 0; r < 3; r++)
        for (int s = 0; s < 3; s++) {
            double v = RI[3 * r] * R[3 * s] + RI[3 * r + 1] * R[3 * s + 1]
                       + RI[3 * r + 2] * R[3 * s + 2];
            I[3 * r + s] = v + m * ((r == s ? cc : 0.0) - c[r] * c[s]);
        }
}

/* the payload rides on its link: add its inertia to the link's body after fk */
static void add_payload(const PlantK *P, Kin *k, double m)
{
    if (!(m > 0.0))
        return;
    int t = P->link;
    double h[3], I[9];
    payload_body(P, k, m, h, I);
    k->m[t] += m;
    for (int r = 0; r < 3; r++) k->h[t][r] += h[r];
    for (int r = 0; r < 9; r++) k->I[t][r] += I[r];
}

/* torque the joints supply for the payload alone at (q, v, a): its RNEA contribution */
static void payload_torque(const PlantK *P, const Kin *k, double m, const double *v,
                           const double *a, double *tau)
{
    int n = k->n, t = P->link;
    double h[3], I[9], vel[6] = {0}, acc[6] = {0}, f1[6], f2[6], hv[6];
    const double *g = P->p.chain.g;
    acc[0] = -g[0]; acc[1] = -g[1]; acc[2] = -g[2];
    for (int i = 0; i <= t; i++) {
        const double *S = k->S[i];
        double vJ[6], c[6];
        for (int r = 0; r < 6; r++) {
            vJ[r] = S[r] * v[i];
            vel[r] += vJ[r];
        }
        crm(vel, vJ, c);
        for (int r = 0; r < 6; r++)
            acc[r] += S[r] * a[i] + c[r];
    }
    payload_body(P, k, m, h, I);
    inertia_apply(m, h, I, acc, f1);
    inertia_apply(m, h, I, vel, hv);
    crf(vel, hv, f2);
    for (int r = 0; r < 6; r++)
        f1[r] += f2[r];
    for (int j = 0; j < n; j++)
        tau[j] = j <= t ? dot6(k->S[j], f1) : 0.0;
}

/* depth of the bucket tip below the ground (<= 0: out of the ground) */
static double tip_depth(const PlantK *P, const Kin *k, const double *q)
{
    int sw = P->swing;
    double pos[3], ex = 1.0, ey = 0.0;
    if (sw >= 0) {
        ex = cos(q[sw]);
        ey = sin(q[sw]);
    }
    tip_kin(&P->p.chain, P->tip, k, pos, NULL, NULL);
    return ground_height(&P->p.soil, P->ng, pos[0] * ex + pos[1] * ey) - pos[2];
}

/* soil the bucket holds out of the ground at bucket angle phi [m^3] */
static double payload_capacity(const PlantK *P, double phi)
{
    const Payload *pl = &P->p.payload;
    double s = -cos(phi);
    double x = (s - pl->s_empty) / (pl->s_hold - pl->s_empty);
    double frac = x >= 1.0 ? 1.0 : (x <= 0.0 ? 0.0 : x * x * (3.0 - 2.0 * x));
    return P->p.soil.bucket_volume * frac;
}

/* out of the ground, what exceeds the capacity at the current tilt falls out */
static void payload_release(const PlantK *P, PlantS *S)
{
    if (!(P->p.payload.density > 0.0) || !(S->v_d > 0.0))
        return;
    int n = P->n;
    Kin k;
    fk(&P->p.chain, n, S->q, &k);
    if (tip_depth(P, &k, S->q) > 0.0)
        return;  /* in the cut the soil around keeps it in */
    double phi = 0.0;
    for (int i = 0; i < n; i++)
        if (P->p.payload.phi_w[i] != 0.0)
            phi += P->p.payload.phi_w[i] * S->q[i];
    double cap = payload_capacity(P, phi);
    if (S->v_d > cap) {
        S->dumped += S->v_d - cap;
        S->v_d = cap;
    }
}

/* ---------------------------------------------------------------------------------- */
/* plant                                                                                */
/* ---------------------------------------------------------------------------------- */
static void plant_current_load(const PlantK *P, PlantS *S, Kin *k)
{
    int n = P->n;
    double m = payload_mass(P, S->v_d);
    if (S->load_valid != 0.0) {
        if (k) {
            fk(&P->p.chain, n, S->q, k);
            add_payload(P, k, m);
        }
        return;
    }
    Kin local;
    Kin *kk = k ? k : &local;
    fk(&P->p.chain, n, S->q, kk);
    if (!tip_load(P, kk, S->q, S->v, S->v_d, S->tau_dis, S->F, &S->fill)) {
        for (int j = 0; j < n; j++) S->tau_dis[j] = 0.0;
        S->F[0] = S->F[1] = S->F[2] = 0.0;
        S->fill = 0.0;
    }
    if (m > 0.0) {
        /* the payload's torque at the acceleration the applied torque gives now (the
           lock's: none, in hydraulic hold) */
        double a[MAXN] = {0}, net[MAXN] = {0};
        add_payload(P, kk, m);
        if (S->held == 0.0) {
            for (int j = 0; j < n; j++) net[j] = S->tau[j] - S->tau_dis[j];
            if (fd_kin(&P->p.chain, kk, S->v, net, a))
                for (int j = 0; j < n; j++) a[j] = 0.0;
        }
        payload_torque(P, kk, m, S->v, a, S->tau_pay);
    } else {
        for (int j = 0; j < n; j++) S->tau_pay[j] = 0.0;
    }
    S->load_valid = 1.0;
}

/* q-double-dot and filling rate at a stage state */
static int plant_accel(const PlantK *P, const double *q, const double *v, double vd,
                       const double *tau, double *a, double *fill)
{
    int n = P->n;
    Kin k;
    double dis[MAXN], F[3], net[MAXN];
    fk(&P->p.chain, n, q, &k);
    if (tip_load(P, &k, q, v, vd, dis, F, fill)) {
        for (int j = 0; j < n; j++) net[j] = tau[j] - dis[j];
    } else {
        for (int j = 0; j < n; j++) net[j] = tau[j];
        *fill = 0.0;
    }
    add_payload(P, &k, payload_mass(P, vd));
    return fd_kin(&P->p.chain, &k, v, net, a);
}

static int plant_step_c(const PlantK *P, PlantS *S, const double *tau)
{
    int n = P->n;
    double h = P->p.dt, vd = S->v_d, a1[MAXN], net[MAXN], f1, qn[MAXN], vn[MAXN], vdn;
    Kin k;
    plant_current_load(P, S, &k);
    for (int j = 0; j < n; j++) net[j] = tau[j] - S->tau_dis[j];
    f1 = S->fill;
    if (fd_kin(&P->p.chain, &k, S->v, net, a1))
        return -1;
    if (P->p.rk4 == 0.0) {
        for (int j = 0; j < n; j++) {
            vn[j] = S->v[j] + h * a1[j];
            qn[j] = S->q[j] + h * vn[j];
        }
        vdn = vd + h * f1;
    } else {
        double hh = 0.5 * h, q2[MAXN], v2[MAXN], q3[MAXN] = {0}, v3[MAXN] = {0}, q4[MAXN],
               v4[MAXN];
        double a2[MAXN], a3[MAXN], a4[MAXN], f2, f3, f4;
        const double *q = S->q, *v = S->v;
        for (int j = 0; j < n; j++) { q2[j] = q[j] + hh * v[j]; v2[j] = v[j] + hh * a1[j]; }
        if (plant_accel(P, q2, v2, vd + hh * f1, tau, a2, &f2)) return -1;
        for (int j = 0; j < n; j++) { q3[j] = q[j] + hh * v2[j]; v3[j] = v[j] + hh * a2[j]; }
        if (plant_accel(P, q3, v3, vd + hh * f2, tau, a3, &f3)) return -1;
        for (int j = 0; j < n; j++) { q4[j] = q[j] + h * v3[j]; v4[j] = v[j] + h * a3[j]; }
        if (plant_accel(P, q4, v4, vd + h * f3, tau, a4, &f4)) return -1;
        double h6 = h / 6.0;
        for (int j = 0; j < n; j++) {
            qn[j] = q[j] + h6 * (v[j] + v4[j] + 2.0 * (v2[j] + v3[j]));
            vn[j] = v[j] + h6 * (a1[j] + a4[j] + 2.0 * (a2[j] + a3[j]));
        }
        vdn = vd + h6 * (f1 + f4 + 2.0 * (f2 + f3));
    }
    for (int j = 0; j < n; j++) {
        S->q[j] = qn[j];
        S->v[j] = vn[j];
        S->tau[j] = tau[j];
    }
    double vdnew = vdn < P->p.soil.bucket_volume ? vdn : P->p.soil.bucket_volume;
    S->dug += vdnew - vd;
    S->v_d = vdnew;
    S->held = 0.0;
    S->load_valid = 0.0;
    payload_release(P, S);
    return 0;
}

static void plant_hold_c(const PlantK *P, PlantS *S)
{
    int n = P->n;
    for (int j = 0; j < n; j++) {
        S->v[j] = 0.0;
        S->tau[j] = 0.0;
    }
    S->held = 1.0;
    S->load_valid = 0.0;
}

/* ---------------------------------------------------------------------------------- */
/* observer (backhoe_dob/core/control/observer.py has the derivation and discretization)        */
/* ---------------------------------------------------------------------------------- */
static int all_finite(int n, const double *x)
{
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

/* returns 0, or 1: terms non-finite at the first sample, 2: estimate non-finite, 3: a step
   dt_ns <= 0 after the first sample (or < 0 at it, where it is not used) */
static int obs_update_c(const ObsK *P, ObsS *S, int64_t dt_ns, const double *q,
                        const double *v, const double *tau, double *out)
{
    int n = P->n;
    double p[MAXN], beta[MAXN];
    Kin k;
    if (S->started != 0.0 ? dt_ns <= 0 : dt_ns < 0)
        return 3;
    fk(&P->p.chain, n, q, &k);
    obs_terms(&P->p.chain, &k, P->p.paper != 0.0, v, p, beta);
    if (S->started == 0.0) {
        if (!all_finite(n, p) || !all_finite(n, beta))
            return 1;
        S->started = 1.0;
        memcpy(S->p, p, n * sizeof(double));
        memcpy(S->beta, beta, n * sizeof(double));
        memmove(out, S->hat, n * sizeof(double));  /* out may be a view of S */
        return 0;
    }
    double kappa[MAXN], dtk[MAXN], z[MAXN], hat[MAXN];
    memcpy(kappa, S->kappa, n * sizeof(double));
    memcpy(dtk, S->dt_kappa, n * sizeof(double));
    memcpy(z, S->z, n * sizeof(double));
    if ((double)dt_ns != S->dt_ns) {
        /* new step size: new discrete gain, the estimate kept continuous */
        double dt = (double)dt_ns * 1e-9;
        for (int i = 0; i < n; i++) {
            kappa[i] = (1.0 - exp(-P->p.k0[i] * dt)) / dt;
            dtk[i] = dt * kappa[i];
            z[i] = S->hat[i] + kappa[i] * S->p[i];
        }
    }
    for (int i = 0; i < n; i++) {
        z[i] = z[i] + dtk[i] * (tau[i] - 0.5 * (S->beta[i] + beta[i]) - S->hat[i]);
        hat[i] = z[i] - kappa[i] * p[i];
    }
    if (!all_finite(n, hat))
        return 2;
    memcpy(S->kappa, kappa, n * sizeof(double));
    memcpy(S->dt_kappa, dtk, n * sizeof(double));
    memcpy(S->z, z, n * sizeof(double));
    S->dt_ns = (double)dt_ns;
    memcpy(S->hat, hat, n * sizeof(double));
    memcpy(S->p, p, n * sizeof(double));
    memcpy(S->beta, beta, n * sizeof(double));
    memcpy(out, hat, n * sizeof(double));
    return 0;
}

/* ---------------------------------------------------------------------------------- */
/* computed-torque controller, eq. (6) with its sign fixed                              */
/* ---------------------------------------------------------------------------------- */
/* returns 0, or -1 for a non-finite command; sat[i] = 1 where the limit clipped */
static int ctrl_update_c(const CtrlK *P, const double *q, const double *v, const double *qd,
                         const double *vd, const double *ad, const double *hat, double *tau,
                         double *sat)
{
    int n = P->n;
    double aref[MAXN] = {0};
    Kin k;
    for (int i = 0; i < n; i++)
        aref[i] = ad[i] + P->p.kp[i] * (qd[i] - q[i]) + P->p.kd[i] * (vd[i] - v[i]);
    fk(&P->p.chain, n, q, &k);
    rnea_kin(&P->p.chain, &k, v, aref, 1, tau);
    if (P->p.use_dob != 0.0 && hat)
        for (int i = 0; i < n; i++)
            tau[i] = tau[i] + hat[i];
    if (!all_finite(n, tau))
        return -1;
    for (int i = 0; i < n; i++) {
        double lim = P->p.lim[i], t = tau[i];
        double o = t > lim ? lim : (t < -lim ? -lim : t);
        sat[i] = o != t ? 1.0 : 0.0;
        tau[i] = o;
    }
    return 0;
}

/* ---------------------------------------------------------------------------------- */
/* reference sampling: piecewise quintic (backhoe_dob/core/control/trajectory.py)              */
/* ---------------------------------------------------------------------------------- */
/*
 * knots (m >= 2), K ((m-1) x 6 x 3d row-major), first/last values: out = (p, v, a) (3d).
 * Returns 0, or -1 (out untouched) for a non-finite t, a non-finite first or last knot, or a
 * segment found for t that does not bracket it (knots[i] <= t < knots[i+1], both finite):
 * whatever the knots hold, only segment 0..m-2 of K is read.  O(1) beyond the bisection;
 * the whole table is checked where it is built (PiecewiseQuintic) and once per run call
 * (knots_ok).
 */
static int quintic_eval(const double *knots, Py_ssize_t m, const double *K, int d,
                        const double *p_first, const double *p_last, double t, double *out)
{
    if (!isfinite(t) || !isfinite(knots[0]) || !isfinite(knots[m - 1]))
        return -1;
    if (t <= knots[0] || t >= knots[m - 1]) {
        const double *p = t <= knots[0] ? p_first : p_last;
        for (int j = 0; j < d; j++) {
            out[j] = p[j];
            out[d + j] = 0.0;
            out[2 * d + j] = 0.0;
        }
        return 0;
    }
    Py_ssize_t lo = 0, hi = m;  /* bisect_right(knots, t) - 1 */
    while (lo < hi) {
        Py_ssize_t mid = lo + (hi - lo) / 2;
        if (t < knots[mid]) hi = mid; else lo = mid + 1;
    }
    Py_ssize_t i = lo - 1;
    if (i < 0 || i > m - 2 || !(knots[i] <= t && t < knots[i + 1]) || !isfinite(knots[i])
        || !isfinite(knots[i + 1]))
        return -1;
    double s = t - knots[i], s2 = s * s;
    double b[6] = {1.0, s, s2, s2 * s, s2 * s2, s2 * s2 * s};
    const double *Ki = K + i * 6 * 3 * d;
    for (int c = 0; c < 3 * d; c++) {
        double acc = 0.0;
        for (int r = 0; r < 6; r++)
            acc += b[r] * Ki[r * 3 * d + c];
        out[c] = acc;
    }
    return 0;
}

/* the whole knot table finite and strictly increasing (m >= 2) */
static int knots_ok(const double *knots, Py_ssize_t m)
{
    int ok = isfinite(knots[0]) && isfinite(knots[m - 1]);
    for (Py_ssize_t i = 0; i + 1 < m; i++)
        ok &= knots[i] < knots[i + 1];  /* false for a NaN; finite ends bound the rest */
    return ok;
}

/* ---------------------------------------------------------------------------------- */
/* hydraulic actuation (backhoe_dob/core/model/hydraulics.py has every equation)        */
/* ---------------------------------------------------------------------------------- */
/*
 * The actuators of a chain's joints (actuator i drives joint i): cylinders from their pin
 * geometry l^2 = c0 + c1 cos q + c2 sin q, the swing motor, chamber pressures with reliefs
 * and make-up valves, proportional valves (first- or second-order spool, deadband, orifice
 * flow with laminar smoothing), constant or load-sensing supply, Stribeck + viscous
 * friction; the plant step integrates the rigid body (plant_accel, the ideal plant's stage)
 * and these together by RK4 in equal substeps; the inner force loop turns a torque command
 * into valve commands; the observer's applied torque comes from measured pressures.
 *
 * Each function mirrors its Python reference operation by operation (the same products in
 * the same order, the same libm calls), so the two agree to rounding (the tests hold them
 * to 1e-12 on each quantity's scale; most values come out bit-identical).
 */
#define SUBSTEPS_MAX 10000   /* RK4 substeps of one plant step (hydraulics.SUBSTEPS_MAX) */
#define FACTOR_MAX 100       /* hydraulics.substep_factor */
#define DEADBAND_EPS 0.005   /* hydraulic_control.DEADBAND_EPS */

/* one actuator, HydraulicModel.pack()'s ACTUATOR_FIELDS */
typedef struct {
    double kind;              /* 0 cylinder, 1 motor */
    double joint;             /* the joint it drives: its own index */
    double c0, c1, c2;        /* l^2 = c0 + c1 cos q + c2 sin q (cylinder) */
    double l_min, stroke;     /* shortest length over the joint range, and the stroke */
    double area_a, area_b;    /* cap and annulus areas (motor: displacement per rad) */
    double vol_a0, vol_b0;    /* dead volumes */
    double vgain_a, vgain_b;  /* dV/dx of each chamber (motor: 0) */
    double k_valve;           /* C_d A_v sqrt(2/rho) */
    double f_coulomb, f_static, v_stribeck, viscous, v_smooth;
} HydAct;

/* the circuit, HydraulicModel.pack(): GLOBAL_FIELDS then MAXN actuators (n_act used) */
typedef struct {
    double n_act;             /* actuators: as many as the chain's joints */
    double beta, p_tank, p_supply;
    double load_sensing;      /* 0 constant supply, 1 load sensing */
    double ls_margin, p_relief, k_relief, p_laminar2, deadband;
    double spool_order;       /* 1 first order, 2 second order */
    double tau_v, omega_v, zeta_v, leakage;
    HydAct act[MAXN];
} HydP;

/* the hydraulic plant's parameters besides its PlantP */
typedef struct {
    HydP hyd;
    double substeps;          /* RK4 substeps per plant step; 0: chosen at each step */
    double substep_factor;    /* every step's substeps times this (2: halved substeps) */
    double stiffness_step;    /* adaptive: the step's stiffest rate times a substep, at most */
    double inertia_floor[MAXN];  /* adaptive: each joint's least effective inertia */
    double sens_exact;        /* 1: transducers read the true pressure (clipped) */
    double sens_step;         /* quantization step [Pa], 0: none */
    double sens_full_scale;   /* readings clipped to [0, full scale] */
    double sens_offset[2 * MAXN];  /* offsets of this run, (A, B) per actuator */
} HydPlantP;

/* the hydraulic plant's state besides its PlantS */
typedef struct {
    double p_a[MAXN], p_b[MAXN];  /* chamber pressures [Pa] */
    double x_v[MAXN], xd_v[MAXN]; /* spool position and rate */
    double u[MAXN];               /* valve command held over the last step */
    double substeps_done;         /* RK4 substeps taken so far */
} HydS;

/* the inner force loop (hydraulic_control.ForceLoop), on the controller's model */
typedef struct {
    HydP hyd;
    double force_gain;        /* k_F [1/s] */
    double deadband_comp;     /* 1: invert the spool overlap */
    double friction_scale;    /* nominal friction scale (feed-forward and applied torque) */
} ForceP;

typedef struct {
    double started;           /* tau_prev holds the last sample's torque */
    double tau_prev[MAXN];    /* torque from the measured pressures at the last sample */
    double saturated[MAXN];   /* 1 where the last command was clipped */
    double force_error[MAXN]; /* F_d - F of the last update [N] */
} ForceS;

/* checked copies (see PlantK), with what the Python reference precomputes */
typedef struct {
    HydP p;
    int n, second_order, load_sensing;
    int motor[MAXN];
    double fsc[MAXN], ivs[MAXN], ivt[MAXN];  /* f_s - f_c, 1/v_stribeck, 1/v_smooth */
    double lag;               /* the spool's lag: tau_v, or 2 zeta / omega */
} HydK;
typedef struct { HydPlantP p; HydK h; int substeps, factor, exact; } HydPlantK;
typedef struct { ForceP p; HydK h; int comp; } ForceK;

static inline double sat1(double x)
{
    return x > 1.0 ? 1.0 : (x < -1.0 ? -1.0 : x);
}

/* valves.deadband: the effective opening of a spool at x with overlap d */
static inline double hyd_deadband(double x, double d)
{
    if (x > d) {
        double y = (x - d) / (1.0 - d);
        return 1.0 < y ? 1.0 : y;     /* Python min(1.0, y) */
    }
    if (x < -d) {
        double y = (x + d) / (1.0 - d);
        return -1.0 > y ? -1.0 : y;   /* max(-1.0, y) */
    }
    return 0.0;
}

/* valves.orifice: g(dp) = dp / (dp^2 + p_tr^2)^(1/4) */
static inline double hyd_orifice(double dp, double lam2)
{
    return dp / sqrt(sqrt(dp * dp + lam2));
}

/* HydraulicModel.supply_pressure: constant, or the highest fed chamber plus the margin */
static double hyd_supply(const HydK *H, const double *pa, const double *pb, const double *x)
{
    if (!H->load_sensing)
        return H->p.p_supply;
    double load = H->p.p_tank;
    for (int i = 0; i < H->n; i++) {
        if (x[i] > 0.0 && pa[i] > load)
            load = pa[i];
        else if (x[i] < 0.0 && pb[i] > load)
            load = pb[i];
    }
    double s = load + H->p.ls_margin;
    return s < H->p.p_supply ? s : H->p.p_supply;  /* min(p_supply, s) */
}

/* Actuator.length_lever: (l, eta) at q; the motor (q, 1) */
static inline void hyd_length_lever(const HydK *H, int i, double q, double *l, double *e)
{
    const HydAct *a = &H->p.act[i];
    if (H->motor[i]) {
        *l = q;
        *e = 1.0;
        return;
    }
    double cq = cos(q), sq = sin(q), s = a->c0 + a->c1 * cq + a->c2 * sq;
    *l = sqrt(0.0 > s ? 0.0 : s);
    *e = *l > 0.0 ? (a->c2 * cq - a->c1 * sq) / (2.0 * *l) : 0.0;
}

/* Actuator.friction: F_f(w) scaled */
static inline double hyd_friction(const HydAct *a, double w, double scale)
{
    double e = w / a->v_stribeck;
    double f = (a->f_coulomb + (a->f_static - a->f_coulomb) * exp(-e * e))
               * tanh(w / a->v_smooth) + a->viscous * w;
    return scale * f;
}

/*
 * HydraulicModel.rates: joint torques and dp_a, dp_b, dx_v, dxd_v at one stage; flow
 * (optional, 2n) the net port flows (Q_A, Q_B) per actuator: valve, relief and make-up.
 */
static void hyd_rates_c(const HydK *H, const double *q, const double *v, const double *pa,
                        const double *pb, const double *xv, const double *xd, const double *u,
                        double *tau, double *dpa, double *dpb, double *dx, double *dxd,
                        double *flow)
{
    const HydP *p = &H->p;
    int n = H->n;
    double beta = p->beta, p_t = p->p_tank, lam2 = p->p_laminar2, d = p->deadband;
    double k_r = p->k_relief, p_r = p->p_relief, c_l = p->leakage, xe[MAXN];
    for (int i = 0; i < n; i++)
        xe[i] = d > 0.0 ? hyd_deadband(xv[i], d) : sat1(xv[i]);
    double p_s = H->load_sensing ? hyd_supply(H, pa, pb, xe) : p->p_supply;
    for (int i = 0; i < n; i++) {
        const HydAct *a = &p->act[i];
        double e, x;
        if (H->motor[i]) {
            e = 1.0;
            x = 0.0;
        } else {
            double cq = cos(q[i]), sq = sin(q[i]);
            double l = sqrt(a->c0 + a->c1 * cq + a->c2 * sq);
            e = (a->c2 * cq - a->c1 * sq) / (2.0 * l);
            x = l - a->l_min;
        }
        double w = e * v[i], s = w * H->ivs[i];
        double f_fric = (a->f_coulomb + H->fsc[i] * exp(-s * s)) * tanh(w * H->ivt[i])
                        + a->viscous * w;
        tau[i] = e * (a->area_a * pa[i] - a->area_b * pb[i] - f_fric);
        double xi = xe[i], qa, qb;
        if (xi > 0.0 || xi < 0.0) {
            double da = xi > 0.0 ? p_s - pa[i] : pa[i] - p_t;
            double db = xi > 0.0 ? pb[i] - p_t : p_s - pb[i];
            qa = a->k_valve * xi * da / sqrt(sqrt(da * da + lam2));
            qb = -a->k_valve * xi * db / sqrt(sqrt(db * db + lam2));
        } else {
            qa = qb = 0.0;
        }
        double ql = c_l * (pa[i] - pb[i]);
        if (pa[i] > p_r)
            qa -= k_r * (pa[i] - p_r);
        else if (pa[i] < p_t)
            qa += k_r * (p_t - pa[i]);
        if (pb[i] > p_r)
            qb -= k_r * (pb[i] - p_r);
        else if (pb[i] < p_t)
            qb += k_r * (p_t - pb[i]);
        if (flow) {
            flow[2 * i] = qa;
            flow[2 * i + 1] = qb;
        }
        dpa[i] = beta / (a->vol_a0 + a->vgain_a * x) * (qa - a->area_a * w - ql);
        dpb[i] = beta / (a->vol_b0 + a->vgain_b * (a->stroke - x)) * (qb + a->area_b * w + ql);
    }
    if (H->second_order) {
        double om = p->omega_v, ze = p->zeta_v, om2 = om * om;
        for (int i = 0; i < n; i++) {
            dx[i] = xd[i];
            dxd[i] = om2 * (sat1(u[i]) - xv[i]) - 2.0 * ze * om * xd[i];
        }
    } else {
        double itv = 1.0 / p->tau_v;
        for (int i = 0; i < n; i++) {
            dx[i] = (sat1(u[i]) - xv[i]) * itv;
            dxd[i] = 0.0;
        }
    }
}

/* HydraulicModel.torque: eta (A_A p_A - A_B p_B - s F_f(eta v)) from pressures (2n, A then
   B per actuator) */
static void hyd_torque_c(const HydK *H, const double *q, const double *v, const double *p,
                         double scale, double *tau)
{
    for (int i = 0; i < H->n; i++) {
        const HydAct *a = &H->p.act[i];
        double l, e;
        hyd_length_lever(H, i, q[i], &l, &e);
        double w = e * v[i];
        tau[i] = e * (a->area_a * p[2 * i] - a->area_b * p[2 * i + 1]
                      - hyd_friction(a, w, scale));
    }
}

/* one RK4 stage: the actuators' torques and rates, then the rigid body's (plant_accel) */
static int hyd_stage(const PlantK *P, const HydK *H, const double *q, const double *v,
                     double vd, const double *pa, const double *pb, const double *xv,
                     const double *xd, const double *u, double *tau, double *acc, double *fill,
                     double *dpa, double *dpb, double *dx, double *dxd)
{
    hyd_rates_c(H, q, v, pa, pb, xv, xd, u, tau, dpa, dpb, dx, dxd, NULL);
    return plant_accel(P, q, v, vd, tau, acc, fill);
}

/*
 * HydraulicModel.substeps_at: the substeps of one plant step from its start (adaptive,
 * substeps 0), the least N with rho dt / N <= stiffness_step, rho a bound of the stiffest
 * rate the step can reach (the Python docstring has each term); acc, dpa, dpb are RK4's
 * first stage, which does not depend on N.  In 1..SUBSTEPS_MAX (NaN: 1).
 */
static int hyd_substeps_at(const PlantK *P, const HydPlantK *HP, const double *q,
                           const double *v, const double *acc, const double *pa,
                           const double *pb, const double *xv, const double *xd,
                           const double *u, const double *dpa, const double *dpb)
{
    const HydK *H = &HP->h;
    const HydP *hp = &H->p;
    const double *m = HP->p.inertia_floor;
    double dt = P->p.dt, beta = hp->beta, p_t = hp->p_tank, p_r = hp->p_relief;
    double k_r = hp->k_relief, c_l = hp->leakage;
    double islope = 1.0 / sqrt(sqrt(hp->p_laminar2));
    double rate = H->second_order ? 2.0 * hp->omega_v : 1.0 / hp->tau_v;
    for (int i = 0; i < H->n; i++) {
        const HydAct *a = &hp->act[i];
        double l, e;
        hyd_length_lever(H, i, q[i], &l, &e);
        double x = l - a->l_min;
        double va = a->vol_a0 + a->vgain_a * x, vb = a->vol_b0 + a->vgain_b * (a->stroke - x);
        double us = sat1(u[i]), o;
        if (H->second_order) {
            double big = fabs(us) > fabs(xv[i]) ? fabs(us) : fabs(xv[i]);  /* Python max */
            o = big + fabs(xd[i]) * dt;
            o = o > 1.0 ? 1.0 : o;
        } else {
            double xs = fabs(sat1(xv[i]));
            o = fabs(us) > xs ? fabs(us) : xs;
        }
        double g = a->k_valve * o * islope, r;
        double reach = fabs(dpa[i]) * dt;
        double relief = (pa[i] + reach >= p_r || pa[i] - reach <= p_t) ? k_r : 0.0;
        r = beta / va * (g + relief + c_l);
        if (r > rate) rate = r;
        reach = fabs(dpb[i]) * dt;
        relief = (pb[i] + reach >= p_r || pb[i] - reach <= p_t) ? k_r : 0.0;
        r = beta / vb * (g + relief + c_l);
        if (r > rate) rate = r;
        double w = fabs(e * v[i]) - fabs(e * acc[i]) * dt;
        w = w < 0.0 ? 0.0 : w;
        double t = tanh(w / a->v_smooth);
        double slope = a->f_static / a->v_smooth * (1.0 - t * t)
                       + (a->f_static - a->f_coulomb) / a->v_stribeck + a->viscous;
        r = e * e * slope / m[i];
        if (r > rate) rate = r;
        double s2 = beta * e * e * (a->area_a * a->area_a / va + a->area_b * a->area_b / vb)
                    / m[i];
        r = s2 > 0.0 ? sqrt(s2) : 0.0;
        if (r > rate) rate = r;
    }
    double xn = dt * rate / HP->p.stiffness_step;
    if (!(xn >= 1.0))
        return 1;
    return xn >= (double)SUBSTEPS_MAX ? SUBSTEPS_MAX : (int)ceil(xn);
}

/* One RK4 stage's trial point: state + c * (the previous stage's derivatives), for the
 * positions (whose derivative is that stage's velocity), velocities, chamber pressures and
 * the valve spool's position and speed (-ffp-contract=off in setup.py: each sum rounded
 * as written, no fused multiply-add). */
static inline void hyd_rk4_advance(int n, double c, const double *q, const double *v,
                                   const double *pa, const double *pb, const double *xv,
                                   const double *xd, const double *dq, const double *dv,
                                   const double *dpa, const double *dpb, const double *dx,
                                   const double *dxd, double *qs, double *vs, double *ps_a,
                                   double *ps_b, double *xs, double *xds)
{
    for (int j = 0; j < n; j++) {
        qs[j] = q[j] + c * dq[j]; vs[j] = v[j] + c * dv[j];
        ps_a[j] = pa[j] + c * dpa[j]; ps_b[j] = pb[j] + c * dpb[j];
        xs[j] = xv[j] + c * dx[j]; xds[j] = xd[j] + c * dxd[j];
    }
}

/*
 * HydraulicPlant.step: u held over dt, the whole state by RK4 in equal substeps (fixed, or
 * chosen from the first stage).  Returns 0, -1 (mass matrix not positive definite), -2
 * (state non-finite: the step was too long for the pressure dynamics) or -3 (a non-finite
 * command); the state is only written on 0.  S->tau becomes the joint torque averaged over
 * the step (RK4's quadrature of the stages').
 */
static int hyd_plant_step_c(const PlantK *P, const HydPlantK *HP, PlantS *S, HydS *X,
                            const double *u_in)
{
    const HydK *H = &HP->h;
    int n = P->n;
    double u[MAXN];  /* the command may be a view of the state */
    memcpy(u, u_in, n * sizeof(double));
    if (!all_finite(n, u))
        return -3;
    double q[MAXN], v[MAXN], pa[MAXN], pb[MAXN], xv[MAXN], xd[MAXN], ti[MAXN];
    for (int j = 0; j < n; j++) {
        q[j] = S->q[j]; v[j] = S->v[j];
        pa[j] = X->p_a[j]; pb[j] = X->p_b[j]; xv[j] = X->x_v[j]; xd[j] = X->xd_v[j];
        ti[j] = 0.0;
    }
    double vd = S->v_d, vd0 = vd, cap = P->p.soil.bucket_volume;
    double t1[MAXN], a1[MAXN], pa1[MAXN], pb1[MAXN], x1[MAXN], xd1[MAXN], f1;
    /* the first stage does not depend on the substep: the adaptive count comes from it */
    if (hyd_stage(P, H, q, v, vd, pa, pb, xv, xd, u, t1, a1, &f1, pa1, pb1, x1, xd1))
        return -1;
    int N = (HP->substeps ? HP->substeps
             : hyd_substeps_at(P, HP, q, v, a1, pa, pb, xv, xd, u, pa1, pb1)) * HP->factor;
    N = N > SUBSTEPS_MAX ? SUBSTEPS_MAX : N;  /* HydraulicModel.step_substeps */
    double h = P->p.dt / (double)N, hh = 0.5 * h, h6 = h / 6.0;
    for (int s = 0; s < N; s++) {
        double t2[MAXN], a2[MAXN], pa2[MAXN], pb2[MAXN], x2[MAXN], xd2[MAXN], f2;
        double t3[MAXN], a3[MAXN], pa3[MAXN], pb3[MAXN], x3[MAXN], xd3[MAXN], f3;
        double t4[MAXN], a4[MAXN], pa4[MAXN], pb4[MAXN], x4[MAXN], xd4[MAXN], f4;
        double qs[MAXN], v2[MAXN], v3[MAXN], v4[MAXN], ps_a[MAXN], ps_b[MAXN], xs[MAXN],
               xds[MAXN];
        if (s > 0 && hyd_stage(P, H, q, v, vd, pa, pb, xv, xd, u, t1, a1, &f1, pa1, pb1, x1,
                               xd1))
            return -1;
        hyd_rk4_advance(n, hh, q, v, pa, pb, xv, xd, v, a1, pa1, pb1, x1, xd1,
                        qs, v2, ps_a, ps_b, xs, xds);
        if (hyd_stage(P, H, qs, v2, vd + hh * f1, ps_a, ps_b, xs, xds, u, t2, a2, &f2, pa2,
                      pb2, x2, xd2))
            return -1;
        hyd_rk4_advance(n, hh, q, v, pa, pb, xv, xd, v2, a2, pa2, pb2, x2, xd2,
                        qs, v3, ps_a, ps_b, xs, xds);
        if (hyd_stage(P, H, qs, v3, vd + hh * f2, ps_a, ps_b, xs, xds, u, t3, a3, &f3, pa3,
                      pb3, x3, xd3))
            return -1;
        hyd_rk4_advance(n, h, q, v, pa, pb, xv, xd, v3, a3, pa3, pb3, x3, xd3,
                        qs, v4, ps_a, ps_b, xs, xds);
        if (hyd_stage(P, H, qs, v4, vd + h * f3, ps_a, ps_b, xs, xds, u, t4, a4, &f4, pa4,
                      pb4, x4, xd4))
            return -1;
        for (int j = 0; j < n; j++) {
            q[j] = q[j] + h6 * (v[j] + v4[j] + 2.0 * (v2[j] + v3[j]));
            v[j] = v[j] + h6 * (a1[j] + a4[j] + 2.0 * (a2[j] + a3[j]));
            pa[j] = pa[j] + h6 * (pa1[j] + pa4[j] + 2.0 * (pa2[j] + pa3[j]));
            pb[j] = pb[j] + h6 * (pb1[j] + pb4[j] + 2.0 * (pb2[j] + pb3[j]));
            xv[j] = xv[j] + h6 * (x1[j] + x4[j] + 2.0 * (x2[j] + x3[j]));
            xd[j] = xd[j] + h6 * (xd1[j] + xd4[j] + 2.0 * (xd2[j] + xd3[j]));
            ti[j] = ti[j] + h6 * (t1[j] + t4[j] + 2.0 * (t2[j] + t3[j]));
        }
        double vdn = vd + h6 * (f1 + f4 + 2.0 * (f2 + f3));
        vd = cap < vdn ? cap : vdn;  /* Python min(vdn, cap) */
        if (!all_finite(n, q) || !all_finite(n, v) || !all_finite(n, pa) || !all_finite(n, pb))
            return -2;  /* refused: no use going on */
    }
    for (int j = 0; j < n; j++) {
        S->q[j] = q[j]; S->v[j] = v[j];
        X->p_a[j] = pa[j]; X->p_b[j] = pb[j]; X->x_v[j] = xv[j]; X->xd_v[j] = xd[j];
        S->tau[j] = ti[j] / P->p.dt;
        X->u[j] = u[j];
    }
    X->substeps_done += (double)N;
    S->dug += vd - vd0;
    S->v_d = vd;
    S->held = 0.0;
    S->load_valid = 0.0;
    payload_release(P, S);
    return 0;
}

/* PressureSensors.read of the true pressures p (2n) with this reading's noise (2n, drawn
   by the caller as 0 + sigma z; NULL: none) */
static void hyd_read(const HydPlantK *HP, int n, const double *p, const double *noise,
                     double *out)
{
    const HydPlantP *s = &HP->p;
    double fs = s->sens_full_scale, step = s->sens_step;
    for (int i = 0; i < 2 * n; i++) {
        double y = p[i];
        if (!HP->exact) {
            y = y + s->sens_offset[i];
            if (noise)
                y = y + noise[i];
            if (step > 0.0)
                y = step * nearbyint(y / step);  /* np.round: half to even */
        }
        y = isnan(y) ? y : (y > 0.0 ? y : 0.0);  /* np.clip(y, 0, fs) */
        out[i] = isnan(y) ? y : (y < fs ? y : fs);
    }
}

/* HydraulicPlant.measure's part in C: the load at the current state into S (as
   plant_update_load) and the transducers' reading (2n) */
static void hyd_measure_c(const PlantK *P, const HydPlantK *HP, PlantS *S, const HydS *X,
                          const double *noise, double *pressure)
{
    int n = P->n;
    double p[2 * MAXN];
    plant_current_load(P, S, NULL);
    for (int i = 0; i < n; i++) {
        p[2 * i] = X->p_a[i];
        p[2 * i + 1] = X->p_b[i];
    }
    hyd_read(HP, n, p, noise, pressure);
}

/*
 * ForceLoop.update: valve commands u (n, in [-1, 1]) for the torque command tau_d at the
 * measured q, v and pressures p (2n), the reference rates v_d and accelerations a_d.
 * Writes FS->saturated and FS->force_error; returns -1 (nothing written) for a non-finite
 * input.
 */
static int force_update_c(const ForceK *F, ForceS *FS, const double *q, const double *v,
                          const double *p, const double *tau_d, const double *v_d,
                          const double *a_d, double *u)
{
    const HydK *H = &F->h;
    const HydP *hp = &H->p;
    int n = H->n;
    if (!all_finite(n, q) || !all_finite(n, v) || !all_finite(n, tau_d)
        || !all_finite(n, v_d) || !all_finite(2 * n, p) || !all_finite(n, a_d))
        return -1;
    double p_t = hp->p_tank, lam2 = hp->p_laminar2, beta = hp->beta, kf = F->p.force_gain;
    double lag = H->lag, d = F->comp ? hp->deadband : 0.0, scale = F->p.friction_scale;
    double floor_g = sqrt(sqrt(lam2));
    double num[MAXN], va[MAXN], vb[MAXN], pa[MAXN], pb[MAXN], err[MAXN];
    for (int i = 0; i < n; i++) {
        const HydAct *a = &hp->act[i];
        double l, e;
        hyd_length_lever(H, i, q[i], &l, &e);
        double x = l - a->l_min;
        va[i] = a->vol_a0 + a->vgain_a * x;
        vb[i] = a->vol_b0 + a->vgain_b * (a->stroke - x);
        pa[i] = p[2 * i];
        pb[i] = p[2 * i + 1];
        double w_ref = e * v_d[i];
        double f_d = tau_d[i] / e + hyd_friction(a, w_ref, scale);
        double f = a->area_a * pa[i] - a->area_b * pb[i];
        err[i] = f_d - f;
        double c = beta * (pow(a->area_a, 2.0) / va[i] + pow(a->area_b, 2.0) / vb[i]);
        double curv = H->motor[i] ? 0.0  /* Actuator.curvature */
            : (-a->c1 * cos(q[i]) - a->c2 * sin(q[i]) - 2.0 * e * e) / (2.0 * l);
        double wd_ref = e * a_d[i] + curv * v_d[i] * v_d[i];
        num[i] = kf * (f_d - f) + c * (w_ref + lag * wd_ref);
    }
    double ps = hyd_supply(H, pa, pb, num);
    for (int i = 0; i < n; i++) {
        const HydAct *a = &hp->act[i];
        double ga, gb;
        if (num[i] >= 0.0) {
            ga = hyd_orifice(ps - pa[i], lam2);
            gb = hyd_orifice(pb[i] - p_t, lam2);
        } else {
            ga = hyd_orifice(pa[i] - p_t, lam2);
            gb = hyd_orifice(ps - pb[i], lam2);
        }
        double b = beta * a->k_valve * (a->area_a * (floor_g > ga ? floor_g : ga) / va[i]
                                        + a->area_b * (floor_g > gb ? floor_g : gb) / vb[i]);
        double x = num[i] / b;
        if (d > 0.0)
            x = (1.0 - d) * x + d * tanh(x / DEADBAND_EPS);
        double s = 0.0;
        if (x > 1.0) {
            x = 1.0;
            s = 1.0;
        } else if (x < -1.0) {
            x = -1.0;
            s = 1.0;
        }
        u[i] = x;
        FS->saturated[i] = s;
        FS->force_error[i] = err[i];
    }
    return 0;
}

/* ForceLoop.applied: the observer's applied torque, the torque from the measured pressures
   averaged over the step as it acted over it ((tau_p(k-1) + tau_p(k)) / 2; the first
   sample's own) */
static void force_applied_c(const ForceK *F, ForceS *FS, const double *q, const double *v,
                            const double *p, double *out)
{
    int n = F->h.n;
    double tp[MAXN];
    hyd_torque_c(&F->h, q, v, p, F->p.friction_scale, tp);
    for (int i = 0; i < n; i++) {
        out[i] = FS->started != 0.0 ? 0.5 * (FS->tau_prev[i] + tp[i]) : tp[i];
        FS->tau_prev[i] = tp[i];
    }
    FS->started = 1.0;
}

/* ---------------------------------------------------------------------------------- */
/* Python glue                                                                          */
/* ---------------------------------------------------------------------------------- */
static PyObject *KernelInputError;  /* bad input: wrong size, not finite (InputError) */

typedef struct {
    Py_buffer view;
    int held;
} Buf;

/* a float64 buffer of at least `need` items (exactly, if exact): C-contiguous, native
   float64 ('d', '<d', '=d' or '@d'), aligned, writable if asked */
static double *buf_get(PyObject *o, Py_ssize_t need, int exact, int writable, Buf *b,
                       const char *what)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    b->held = 0;
    if (PyObject_GetBuffer(o, &b->view, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(KernelInputError, "%s must be a contiguous%s float64 array", what,
                     writable ? " writable" : "");
        return NULL;
    }
    b->held = 1;
    const char *f = b->view.format;
    if (f && (f[0] == '<' || f[0] == '=' || f[0] == '@'))
        f++;
    if (b->view.itemsize != 8 || !f || f[0] != 'd' || f[1] != '\0') {
        PyErr_Format(KernelInputError, "%s must be float64", what);
        return NULL;
    }
    if ((uintptr_t)b->view.buf % sizeof(double) != 0) {
        PyErr_Format(KernelInputError, "%s must be an aligned float64 array", what);
        return NULL;
    }
    Py_ssize_t len = b->view.len / 8;
    if (exact ? len != need : len < need) {
        PyErr_Format(KernelInputError, "%s needs %zd values, got %zd", what, need, len);
        return NULL;
    }
    return (double *)b->view.buf;
}

static void buf_release(Buf *b, int count)
{
    for (int i = 0; i < count; i++)
        if (b[i].held) {
            PyBuffer_Release(&b[i].view);
            b[i].held = 0;
        }
}

#define NBLOCK(T) ((Py_ssize_t)(sizeof(T) / sizeof(double)))

/* times and steps in ns are kept within +-(2^62 - 1) ns (146 years): a run's clock and every
   difference of two such times then fit int64, so nothing wraps */
#define TIME_LIMIT_NS INT64_C(4611686018427387903)
/* rows (offset + steps) of a run: rows * MAXN items still fit Py_ssize_t */
#define ROWS_LIMIT (PY_SSIZE_T_MAX / MAXN)

static int check_nargs(Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments (%zd given)", name, want, nargs);
        return -1;
    }
    return 0;
}

/* x as an int if it is an integer in lo..hi, checked as a double (NaN, inf, 1e300 and
   fractions refused before any cast); else -1 with KernelInputError set */
static int get_index(double x, int lo, int hi, const char *block, const char *what, int *out)
{
    if (x >= (double)lo && x <= (double)hi && x == floor(x)) {
        *out = (int)x;
        return 0;
    }
    PyObject *v = PyFloat_FromDouble(x);
    if (v) {
        PyErr_Format(KernelInputError, "%s: %s must be an integer in %d..%d, got %R", block,
                     what, lo, hi, v);
        Py_DECREF(v);
    }
    return -1;
}

/* a Python int in lo..hi (out of range: KernelInputError; not an int: TypeError) */
static int get_int64(PyObject *x, int64_t lo, int64_t hi, const char *what, int64_t *out)
{
    int overflow = 0;
    long long v = PyLong_AsLongLongAndOverflow(x, &overflow);
    if (v == -1 && !overflow && PyErr_Occurred())
        return -1;
    if (overflow || v < lo || v > hi) {
        if (overflow)
            PyErr_Format(KernelInputError, "%s must be in %lld..%lld, got an int beyond 64 bits",
                         what, (long long)lo, (long long)hi);
        else
            PyErr_Format(KernelInputError, "%s must be in %lld..%lld, got %lld", what,
                         (long long)lo, (long long)hi, v);
        return -1;
    }
    *out = v;
    return 0;
}

static int chain_check(const Chain *c, const char *block, int *n, int *tip)
{
    if (get_index(c->n, 1, MAXN, block, "joint count n", n) < 0)
        return -1;
    return get_index(c->tip_parent, 0, *n - 1, block, "tip_parent", tip);
}

/* a parameter block: exactly `items` float64 copied into dst (the caller's is not kept) */
static int block_copy(PyObject *o, void *dst, Py_ssize_t items, const char *what)
{
    Buf b;
    const double *src = buf_get(o, items, 1, 0, &b, what);
    if (src)
        memcpy(dst, src, (size_t)items * sizeof(double));
    buf_release(&b, 1);
    return src ? 0 : -1;
}

static int chain_get(PyObject *o, ChainK *K)
{
    if (block_copy(o, &K->c, NBLOCK(Chain), "chain") < 0)
        return -1;
    return chain_check(&K->c, "chain", &K->n, &K->tip);
}

static int plant_get(PyObject *o, PlantK *K)
{
    static const char what[] = "plant parameters";
    if (block_copy(o, &K->p, NBLOCK(PlantP), what) < 0
        || chain_check(&K->p.chain, what, &K->n, &K->tip) < 0
        || get_index(K->p.swing, -1, K->n - 1, what, "swing", &K->swing) < 0
        || get_index(K->p.payload.link, 0, K->n - 1, what, "payload link", &K->link) < 0
        || get_index(K->p.soil.ng, 1, MAXG, what, "ground points ng", &K->ng) < 0)
        return -1;
    return 0;
}

static int obs_get(PyObject *o, ObsK *K)
{
    static const char what[] = "observer parameters";
    int tip;
    if (block_copy(o, &K->p, NBLOCK(ObsP), what) < 0)
        return -1;
    return chain_check(&K->p.chain, what, &K->n, &tip);
}

static int ctrl_get(PyObject *o, CtrlK *K)
{
    static const char what[] = "controller parameters";
    int tip;
    if (block_copy(o, &K->p, NBLOCK(CtrlP), what) < 0)
        return -1;
    return chain_check(&K->p.chain, what, &K->n, &tip);
}

/* --- chain functions: f(chain, q[, v[, x]], out...) --- */
enum { K_CRBA, K_RNEA, K_NLE, K_GRAV, K_ABA, K_CORIOLIS, K_TIP, K_MOMENTUM };

static PyObject *chain_call(PyObject *const *args, Py_ssize_t nargs, int which)
{
    static const char *names[] = {"crba", "rnea", "nle", "gravity", "aba", "coriolis", "tip",
                                  "momentum"};
    static const int nin[] = {1, 3, 2, 1, 3, 2, 1, 2};   /* state arguments after chain */
    static const int nout[] = {1, 1, 1, 1, 1, 1, 3, 3};
    Buf b[8];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    ChainK K;
    if (check_nargs(nargs, 1 + nin[which] + nout[which], names[which]) < 0
        || chain_get(args[0], &K) < 0)
        return NULL;
    const Chain *ch = &K.c;
    int n = K.n;
    const double *x[3] = {NULL, NULL, NULL};
    static const char *innames[] = {"q", "v", "a/tau"};
    for (int i = 0; i < nin[which]; i++) {
        x[i] = buf_get(args[1 + i], n, 1, 0, &b[1 + i], innames[i]);
        if (!x[i]) goto done;
    }
    double *o[3] = {NULL, NULL, NULL};
    Py_ssize_t osz[3] = {n, n, n};
    if (which == K_CRBA || which == K_CORIOLIS) osz[0] = (Py_ssize_t)n * n;
    if (which == K_TIP) { osz[0] = 3; osz[1] = 3 * (Py_ssize_t)n; osz[2] = 9; }
    for (int i = 0; i < nout[which]; i++) {
        o[i] = buf_get(args[1 + nin[which] + i], osz[i], 1, 1, &b[1 + nin[which] + i], "out");
        if (!o[i]) goto done;
    }
    Kin k;
    fk(ch, n, x[0], &k);
    switch (which) {
    case K_CRBA: crba_kin(ch, &k, o[0]); break;
    case K_RNEA: rnea_kin(ch, &k, x[1], x[2], 1, o[0]); break;
    case K_NLE: rnea_kin(ch, &k, x[1], NULL, 1, o[0]); break;
    case K_GRAV: rnea_kin(ch, &k, NULL, NULL, 1, o[0]); break;
    case K_ABA:
        if (fd_kin(ch, &k, x[1], x[2], o[0])) {
            PyErr_SetString(KernelInputError, "mass matrix is not positive definite");
            goto done;
        }
        break;
    case K_CORIOLIS: coriolis_kin(&k, x[1], o[0]); break;
    case K_TIP: tip_kin(ch, K.tip, &k, o[0], o[1], o[2]); break;
    case K_MOMENTUM: {
        /* o[0] = p = M v, o[1] = C^T v, o[2] = G */
        double beta[MAXN];
        obs_terms(ch, &k, 0, x[1], o[0], beta);
        rnea_kin(ch, &k, NULL, NULL, 1, o[2]);
        for (int i = 0; i < n; i++)
            o[1][i] = o[2][i] - beta[i];
        break;
    }
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 8);
    return ret;
}

#define CHAIN_FN(name, which) \
    static PyObject *py_##name(PyObject *self, PyObject *const *args, Py_ssize_t nargs) \
    { (void)self; return chain_call(args, nargs, which); }
CHAIN_FN(crba, K_CRBA)
CHAIN_FN(rnea, K_RNEA)
CHAIN_FN(nle, K_NLE)
CHAIN_FN(gravity, K_GRAV)
CHAIN_FN(aba, K_ABA)
CHAIN_FN(coriolis, K_CORIOLIS)
CHAIN_FN(tip, K_TIP)
CHAIN_FN(momentum, K_MOMENTUM)

/* plant_step(P, S, tau) */
static PyObject *py_plant_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[3];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    (void)self;
    if (check_nargs(nargs, 3, "plant_step") < 0 || plant_get(args[0], &P) < 0) return NULL;
    PlantS *S = (PlantS *)buf_get(args[1], NBLOCK(PlantS), 1, 1, &b[1], "plant state");
    if (!S) goto done;
    const double *tau = buf_get(args[2], P.n, 1, 0, &b[2], "tau");
    if (!tau) goto done;
    if (plant_step_c(&P, S, tau)) {
        PyErr_SetString(KernelInputError, "mass matrix is not positive definite");
        goto done;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 3);
    return ret;
}

/* plant_step_n(P, S, tau, n): n >= 0 steps with tau held, as n plant_step calls */
static PyObject *py_plant_step_n(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[3];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    int64_t count;
    (void)self;
    if (check_nargs(nargs, 4, "plant_step_n") < 0
        || get_int64(args[3], 0, PY_SSIZE_T_MAX, "step count", &count) < 0
        || plant_get(args[0], &P) < 0)
        return NULL;
    PlantS *S = (PlantS *)buf_get(args[1], NBLOCK(PlantS), 1, 1, &b[1], "plant state");
    if (!S) goto done;
    const double *tau = buf_get(args[2], P.n, 1, 0, &b[2], "tau");
    if (!tau) goto done;
    for (int64_t i = 0; i < count; i++)
        if (plant_step_c(&P, S, tau)) {
            PyErr_SetString(KernelInputError, "mass matrix is not positive definite");
            goto done;
        }
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 3);
    return ret;
}

/* plant_hold(P, S) */
static PyObject *py_plant_hold(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[2];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    (void)self;
    if (check_nargs(nargs, 2, "plant_hold") < 0 || plant_get(args[0], &P) < 0) return NULL;
    PlantS *S = (PlantS *)buf_get(args[1], NBLOCK(PlantS), 1, 1, &b[1], "plant state");
    if (S) {
        plant_hold_c(&P, S);
        ret = Py_None;
        Py_INCREF(ret);
    }
    buf_release(b, 2);
    return ret;
}

/* plant_update_load(P, S): the load at the current state into S (cached) */
static PyObject *py_plant_update_load(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[2];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    (void)self;
    if (check_nargs(nargs, 2, "plant_update_load") < 0 || plant_get(args[0], &P) < 0)
        return NULL;
    PlantS *S = (PlantS *)buf_get(args[1], NBLOCK(PlantS), 1, 1, &b[1], "plant state");
    if (S) {
        plant_current_load(&P, S, NULL);
        ret = Py_None;
        Py_INCREF(ret);
    }
    buf_release(b, 2);
    return ret;
}

/* the arguments (P, q, v, v_d) at args[0..3] of the plant's state functions, or -1 */
static int plant_state_args(PyObject *const *args, Buf *b, PlantK *P, const double **q,
                            const double **v, double *vd)
{
    *vd = PyFloat_AsDouble(args[3]);
    if ((*vd == -1.0 && PyErr_Occurred()) || plant_get(args[0], P) < 0) return -1;
    *q = buf_get(args[1], P->n, 1, 0, &b[1], "q");
    *v = *q ? buf_get(args[2], P->n, 1, 0, &b[2], "v") : NULL;
    return *v ? 0 : -1;
}

/* plant_load(P, q, v, v_d, out_tau_dis, out_F) -> fill rate, or None out of the ground */
static PyObject *py_plant_load(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[5];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    const double *q, *v;
    double vd;
    (void)self;
    if (check_nargs(nargs, 6, "plant_load") < 0) return NULL;
    if (plant_state_args(args, b, &P, &q, &v, &vd) < 0) goto done;
    double *dis = buf_get(args[4], P.n, 1, 1, &b[3], "out");
    double *F = dis ? buf_get(args[5], 3, 1, 1, &b[4], "out") : NULL;
    if (!F) goto done;
    Kin k;
    double fill;
    fk(&P.p.chain, P.n, q, &k);
    if (tip_load(&P, &k, q, v, vd, dis, F, &fill)) {
        ret = PyFloat_FromDouble(fill);
    } else {
        ret = Py_None;
        Py_INCREF(ret);
    }
done:
    buf_release(b, 5);
    return ret;
}

/* plant_accel(P, q, v, v_d, tau, out_a) -> fill rate: q-double-dot at a stage state, the
   payload of mass density * v_d included */
static PyObject *py_plant_accel(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[5];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    const double *q, *v;
    double vd, fill;
    (void)self;
    if (check_nargs(nargs, 6, "plant_accel") < 0) return NULL;
    if (plant_state_args(args, b, &P, &q, &v, &vd) < 0) goto done;
    const double *tau = buf_get(args[4], P.n, 1, 0, &b[3], "tau");
    double *a = tau ? buf_get(args[5], P.n, 1, 1, &b[4], "out") : NULL;
    if (!a) goto done;
    if (plant_accel(&P, q, v, vd, tau, a, &fill)) {
        PyErr_SetString(KernelInputError, "mass matrix is not positive definite");
        goto done;
    }
    ret = PyFloat_FromDouble(fill);
done:
    buf_release(b, 5);
    return ret;
}

/* payload_torque(P, q, v, v_d, a, out): the payload's torque at (q, v, a) */
static PyObject *py_payload_torque(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[5];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    const double *q, *v;
    double vd;
    (void)self;
    if (check_nargs(nargs, 6, "payload_torque") < 0) return NULL;
    if (plant_state_args(args, b, &P, &q, &v, &vd) < 0) goto done;
    const double *a = buf_get(args[4], P.n, 1, 0, &b[3], "a");
    double *out = a ? buf_get(args[5], P.n, 1, 1, &b[4], "out") : NULL;
    if (!out) goto done;
    Kin k;
    fk(&P.p.chain, P.n, q, &k);
    payload_torque(&P, &k, payload_mass(&P, vd), v, a, out);
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 5);
    return ret;
}

/* obs_update(P, S, dt_ns, q, v, tau, out): dt_ns > 0 (ignored, >= 0, at the first sample) */
static PyObject *py_obs_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[6];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    ObsK P;
    int64_t dt_ns;
    (void)self;
    if (check_nargs(nargs, 7, "obs_update") < 0
        || get_int64(args[2], -TIME_LIMIT_NS, TIME_LIMIT_NS, "observer step dt_ns", &dt_ns) < 0
        || obs_get(args[0], &P) < 0)
        return NULL;
    int n = P.n;
    ObsS *S = (ObsS *)buf_get(args[1], NBLOCK(ObsS), 1, 1, &b[1], "observer state");
    if (!S) goto done;
    const double *q = buf_get(args[3], n, 1, 0, &b[2], "q");
    const double *v = q ? buf_get(args[4], n, 1, 0, &b[3], "v") : NULL;
    const double *tau = v ? buf_get(args[5], n, 1, 0, &b[4], "tau") : NULL;
    double *out = tau ? buf_get(args[6], n, 1, 1, &b[5], "out") : NULL;
    if (!out) goto done;
    int rc = obs_update_c(&P, S, dt_ns, q, v, tau, out);
    if (rc == 1)
        PyErr_SetString(KernelInputError,
                        "observer input is too large to start from; sample dropped");
    else if (rc == 2)
        PyErr_SetString(KernelInputError,
                        "observer input made the estimate non-finite; sample dropped");
    else if (rc == 3)
        PyErr_Format(KernelInputError, "observer step dt_ns must be > 0 after the first "
                     "sample (>= 0 at it), got %lld; sample dropped", (long long)dt_ns);
    else {
        ret = Py_None;
        Py_INCREF(ret);
    }
done:
    buf_release(b, 6);
    return ret;
}

/* ctrl_update(P, q, v, q_d, v_d, a_d, hat_or_None, out_tau, out_sat) -> saturated? */
static PyObject *py_ctrl_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[9];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    CtrlK P;
    (void)self;
    if (check_nargs(nargs, 9, "ctrl_update") < 0 || ctrl_get(args[0], &P) < 0) return NULL;
    int n = P.n;
    static const char *nm[] = {"q", "v", "q_d", "v_d", "a_d"};
    const double *x[5];
    for (int i = 0; i < 5; i++) {
        x[i] = buf_get(args[1 + i], n, 1, 0, &b[1 + i], nm[i]);
        if (!x[i]) goto done;
    }
    const double *hat = NULL;
    if (args[6] != Py_None) {
        hat = buf_get(args[6], n, 1, 0, &b[6], "estimate");
        if (!hat) goto done;
    }
    double *tau = buf_get(args[7], n, 1, 1, &b[7], "out");
    double *sat = tau ? buf_get(args[8], n, 1, 1, &b[8], "out") : NULL;
    if (!sat) goto done;
    if (ctrl_update_c(&P, x[0], x[1], x[2], x[3], x[4], hat, tau, sat)) {
        PyErr_SetString(KernelInputError,
                        "non-finite state, reference or estimate: no command computed");
        goto done;
    }
    int any = 0;
    for (int i = 0; i < n; i++) any |= sat[i] != 0.0;
    ret = PyBool_FromLong(any);
done:
    buf_release(b, 9);
    return ret;
}

static void time_error(double t)
{
    PyObject *v = PyFloat_FromDouble(t);
    if (v) {
        PyErr_Format(KernelInputError, "reference time must be finite, got %R", v);
        Py_DECREF(v);
    }
}

static const char knots_error[] = "reference knots must be finite and strictly increasing";

/* K of (m - 1) segments of d values: its (m - 1) * 18 * d items, or -1 (error set) */
static Py_ssize_t table_size(Py_ssize_t m, Py_ssize_t d)
{
    if (m < 2 || d < 1 || d > INT_MAX / 18 || m - 1 > PY_SSIZE_T_MAX / (18 * d)) {
        PyErr_Format(KernelInputError, "reference table of %zd knots of %zd values is too large",
                     m, d);
        return -1;
    }
    return (m - 1) * 18 * d;
}

/* quintic(knots, K, p_first, p_last, t, out) */
static PyObject *py_quintic(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[5];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    (void)self;
    if (check_nargs(nargs, 6, "quintic") < 0) return NULL;
    double t = PyFloat_AsDouble(args[4]);
    if (t == -1.0 && PyErr_Occurred()) return NULL;
    if (!isfinite(t)) {
        time_error(t);
        return NULL;
    }
    const double *knots = buf_get(args[0], 2, 0, 0, &b[0], "knots");
    if (!knots) goto done;
    Py_ssize_t m = b[0].view.len / 8;
    const double *pf = buf_get(args[2], 1, 0, 0, &b[2], "p_first");
    if (!pf) goto done;
    Py_ssize_t d = b[2].view.len / 8, size = table_size(m, d);
    if (size < 0) goto done;
    const double *K = buf_get(args[1], size, 1, 0, &b[1], "K");
    const double *pl = K ? buf_get(args[3], d, 1, 0, &b[3], "p_last") : NULL;
    if (!pl) goto done;
    double *out = buf_get(args[5], 3 * d, 1, 1, &b[4], "out");
    if (!out) goto done;
    if (quintic_eval(knots, m, K, (int)d, pf, pl, t, out) < 0) {
        PyErr_SetString(KernelInputError, knots_error);
        goto done;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 5);
    return ret;
}

/* --- hydraulic actuation: blocks and entry points --- */
/* the actuators' indices and counts, checked as doubles (n_chain: the joints they must
   drive, or 0 where no chain is given: any 1..MAXN); fills what the kernels precompute */
static int hyd_check(HydK *K, const char *what, int n_chain)
{
    HydP *p = &K->p;
    int lo = n_chain > 0 ? n_chain : 1, hi = n_chain > 0 ? n_chain : MAXN, order, joint;
    if (get_index(p->n_act, lo, hi, what, "actuator count n_act", &K->n) < 0
        || get_index(p->load_sensing, 0, 1, what, "load_sensing", &K->load_sensing) < 0
        || get_index(p->spool_order, 1, 2, what, "spool_order", &order) < 0)
        return -1;
    K->second_order = order == 2;
    for (int i = 0; i < K->n; i++) {
        HydAct *a = &p->act[i];
        char name[40];
        snprintf(name, sizeof name, "actuator %d kind", i);
        if (get_index(a->kind, 0, 1, what, name, &K->motor[i]) < 0)
            return -1;
        snprintf(name, sizeof name, "actuator %d joint", i);
        if (get_index(a->joint, i, i, what, name, &joint) < 0)
            return -1;
        K->fsc[i] = a->f_static - a->f_coulomb;
        K->ivs[i] = 1.0 / a->v_stribeck;
        K->ivt[i] = 1.0 / a->v_smooth;
    }
    K->lag = K->second_order ? 2.0 * p->zeta_v / p->omega_v : p->tau_v;
    return 0;
}

static int hyd_get(PyObject *o, HydK *K, int n_chain)
{
    static const char what[] = "hydraulic parameters";
    if (block_copy(o, &K->p, NBLOCK(HydP), what) < 0)
        return -1;
    return hyd_check(K, what, n_chain);
}

static int hyd_plant_get(PyObject *o, HydPlantK *K, int n_chain)
{
    static const char what[] = "hydraulic plant parameters";
    if (block_copy(o, &K->p, NBLOCK(HydPlantP), what) < 0)
        return -1;
    K->h.p = K->p.hyd;
    if (hyd_check(&K->h, what, n_chain) < 0
        || get_index(K->p.substeps, 0, SUBSTEPS_MAX, what, "substeps", &K->substeps) < 0
        || get_index(K->p.substep_factor, 1, FACTOR_MAX, what, "substep_factor",
                     &K->factor) < 0
        || get_index(K->p.sens_exact, 0, 1, what, "sens_exact", &K->exact) < 0)
        return -1;
    return 0;
}

static int force_get(PyObject *o, ForceK *K, int n_chain)
{
    static const char what[] = "force loop parameters";
    if (block_copy(o, &K->p, NBLOCK(ForceP), what) < 0)
        return -1;
    K->h.p = K->p.hyd;
    if (hyd_check(&K->h, what, n_chain) < 0
        || get_index(K->p.deadband_comp, 0, 1, what, "deadband_comp", &K->comp) < 0)
        return -1;
    return 0;
}

/* hyd_rates(H, q, v, x, u, out_tau, out_rates, out_flow): x = (p_a, p_b, x_v, xd_v), 4n;
   out_rates their rates (4n); out_flow (Q_A, Q_B) per actuator (2n) */
static PyObject *py_hyd_rates(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[8];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    HydK H;
    (void)self;
    if (check_nargs(nargs, 8, "hyd_rates") < 0 || hyd_get(args[0], &H, 0) < 0) return NULL;
    int n = H.n;
    const double *q = buf_get(args[1], n, 1, 0, &b[1], "q");
    const double *v = q ? buf_get(args[2], n, 1, 0, &b[2], "v") : NULL;
    const double *x = v ? buf_get(args[3], 4 * n, 1, 0, &b[3], "x") : NULL;
    const double *u = x ? buf_get(args[4], n, 1, 0, &b[4], "u") : NULL;
    double *tau = u ? buf_get(args[5], n, 1, 1, &b[5], "out") : NULL;
    double *r = tau ? buf_get(args[6], 4 * n, 1, 1, &b[6], "out") : NULL;
    double *flow = r ? buf_get(args[7], 2 * n, 1, 1, &b[7], "out") : NULL;
    if (!flow) goto done;
    double xl[4 * MAXN];  /* the state is read whole before any output is written */
    memcpy(xl, x, 4 * n * sizeof(double));
    hyd_rates_c(&H, q, v, xl, xl + n, xl + 2 * n, xl + 3 * n, u, tau, r, r + n, r + 2 * n,
                r + 3 * n, flow);
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 8);
    return ret;
}

/* hyd_torque(H, q, v, p, scale, out): joint torques from pressures p (2n) */
static PyObject *py_hyd_torque(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[6];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    HydK H;
    (void)self;
    if (check_nargs(nargs, 6, "hyd_torque") < 0) return NULL;
    double scale = PyFloat_AsDouble(args[4]);
    if ((scale == -1.0 && PyErr_Occurred()) || hyd_get(args[0], &H, 0) < 0) return NULL;
    int n = H.n;
    const double *q = buf_get(args[1], n, 1, 0, &b[1], "q");
    const double *v = q ? buf_get(args[2], n, 1, 0, &b[2], "v") : NULL;
    const double *p = v ? buf_get(args[3], 2 * n, 1, 0, &b[3], "pressure") : NULL;
    double *out = p ? buf_get(args[5], n, 1, 1, &b[5], "out") : NULL;
    if (!out) goto done;
    hyd_torque_c(&H, q, v, p, scale, out);
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 6);
    return ret;
}

/* the plant's blocks (P, HP, S, X) at args[0..3], checked against each other */
static int hyd_plant_args(PyObject *const *args, Buf *b, PlantK *P, HydPlantK *HP,
                          PlantS **S, HydS **X)
{
    if (plant_get(args[0], P) < 0 || hyd_plant_get(args[1], HP, P->n) < 0)
        return -1;
    *S = (PlantS *)buf_get(args[2], NBLOCK(PlantS), 1, 1, &b[2], "plant state");
    *X = *S ? (HydS *)buf_get(args[3], NBLOCK(HydS), 1, 1, &b[3], "hydraulic state") : NULL;
    return *X ? 0 : -1;
}

/* hyd_plant_step(P, HP, S, X, u): one plant step with the valve commands u held */
static PyObject *py_hyd_plant_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[5];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    HydPlantK HP;
    PlantS *S;
    HydS *X;
    (void)self;
    if (check_nargs(nargs, 5, "hyd_plant_step") < 0) return NULL;
    if (hyd_plant_args(args, b, &P, &HP, &S, &X) < 0) goto done;
    const double *u = buf_get(args[4], P.n, 1, 0, &b[4], "u");
    if (!u) goto done;
    int rc = hyd_plant_step_c(&P, &HP, S, X, u);
    if (rc == -1)
        PyErr_SetString(KernelInputError, "mass matrix is not positive definite");
    else if (rc == -2)
        PyErr_SetString(KernelInputError, "hydraulic plant state became non-finite (a step "
                        "too long for the pressure dynamics: raise hydraulics.substeps)");
    else if (rc == -3)
        PyErr_SetString(KernelInputError, "plant refused a non-finite valve command");
    else {
        ret = Py_None;
        Py_INCREF(ret);
    }
done:
    buf_release(b, 5);
    return ret;
}

/* hyd_plant_measure(P, HP, S, X, noise_or_None, out_pressure): the load at the current
   state into S and the transducers' reading (2n) with this reading's noise (2n) */
static PyObject *py_hyd_plant_measure(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[6];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    PlantK P;
    HydPlantK HP;
    PlantS *S;
    HydS *X;
    (void)self;
    if (check_nargs(nargs, 6, "hyd_plant_measure") < 0) return NULL;
    if (hyd_plant_args(args, b, &P, &HP, &S, &X) < 0) goto done;
    const double *noise = NULL;
    if (args[4] != Py_None) {
        noise = buf_get(args[4], 2 * P.n, 1, 0, &b[4], "noise");
        if (!noise) goto done;
    }
    double *out = buf_get(args[5], 2 * P.n, 1, 1, &b[5], "out");
    if (!out) goto done;
    double nl[2 * MAXN];  /* the noise may be a view of the output */
    if (noise) memcpy(nl, noise, 2 * P.n * sizeof(double));
    hyd_measure_c(&P, &HP, S, X, noise ? nl : NULL, out);
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 6);
    return ret;
}

/* the force loop's (F, FS, q, v, p) at args[0..4] */
static int force_args(PyObject *const *args, Buf *b, ForceK *F, ForceS **FS,
                      const double **q, const double **v, const double **p)
{
    if (force_get(args[0], F, 0) < 0)
        return -1;
    int n = F->h.n;
    *FS = (ForceS *)buf_get(args[1], NBLOCK(ForceS), 1, 1, &b[1], "force loop state");
    *q = *FS ? buf_get(args[2], n, 1, 0, &b[2], "q") : NULL;
    *v = *q ? buf_get(args[3], n, 1, 0, &b[3], "v") : NULL;
    *p = *v ? buf_get(args[4], 2 * n, 1, 0, &b[4], "pressure") : NULL;
    return *p ? 0 : -1;
}

/* force_update(F, FS, q, v, p, tau_d, v_d, a_d, out_u) -> saturated? */
static PyObject *py_force_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[9];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    ForceK F;
    ForceS *FS;
    const double *q, *v, *p;
    (void)self;
    if (check_nargs(nargs, 9, "force_update") < 0) return NULL;
    if (force_args(args, b, &F, &FS, &q, &v, &p) < 0) goto done;
    int n = F.h.n;
    const double *td = buf_get(args[5], n, 1, 0, &b[5], "tau_d");
    const double *vd = td ? buf_get(args[6], n, 1, 0, &b[6], "v_d") : NULL;
    const double *ad = vd ? buf_get(args[7], n, 1, 0, &b[7], "a_d") : NULL;
    double *u = ad ? buf_get(args[8], n, 1, 1, &b[8], "out") : NULL;
    if (!u) goto done;
    /* inputs copied whole: the output or the state may be a view of them */
    double in[7 * MAXN];
    memcpy(in, q, n * sizeof(double));
    memcpy(in + n, v, n * sizeof(double));
    memcpy(in + 2 * n, p, 2 * n * sizeof(double));
    memcpy(in + 4 * n, td, n * sizeof(double));
    memcpy(in + 5 * n, vd, n * sizeof(double));
    memcpy(in + 6 * n, ad, n * sizeof(double));
    if (force_update_c(&F, FS, in, in + n, in + 2 * n, in + 4 * n, in + 5 * n, in + 6 * n,
                       u) < 0) {
        PyErr_SetString(KernelInputError,
                        "non-finite state, pressure or torque: no valve command");
        goto done;
    }
    int any = 0;
    for (int i = 0; i < n; i++) any |= FS->saturated[i] != 0.0;
    ret = PyBool_FromLong(any);
done:
    buf_release(b, 9);
    return ret;
}

/* force_applied(F, FS, q, v, p, out): the observer's applied torque from the pressures */
static PyObject *py_force_applied(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Buf b[6];
    memset(b, 0, sizeof b);
    PyObject *ret = NULL;
    ForceK F;
    ForceS *FS;
    const double *q, *v, *p;
    (void)self;
    if (check_nargs(nargs, 6, "force_applied") < 0) return NULL;
    if (force_args(args, b, &F, &FS, &q, &v, &p) < 0) goto done;
    int n = F.h.n;
    double *out = buf_get(args[5], n, 1, 1, &b[5], "out");
    if (!out) goto done;
    double in[4 * MAXN];
    memcpy(in, q, n * sizeof(double));
    memcpy(in + n, v, n * sizeof(double));
    memcpy(in + 2 * n, p, 2 * n * sizeof(double));
    force_applied_c(&F, FS, in, in + n, in + 2 * n, out);
    ret = Py_None;
    Py_INCREF(ret);
done:
    buf_release(b, 6);
    return ret;
}

/* ---------------------------------------------------------------------------------- */
/* the fused closed loop: the node graph's step, in its order, from the same functions  */
/* ---------------------------------------------------------------------------------- */
#define NHYDBUF 11  /* hydraulic buffers of one simulation's dict */

/* the hydraulic part of a fused loop (actuation: hydraulic, hyd_loop_step) */
typedef struct {
    int on;
    HydPlantK hp; HydS *hs;            /* parameters: checked copies */
    ForceK fp; ForceS *fs;
    const double *pnoise;              /* steps x 2n transducer noise, or NULL */
    /* records, steps x ..., each may be NULL: measured and true pressures (2n), valve
       commands, spools, the true torque over the last step, the observer's applied torque */
    double *rp, *rpt, *ru, *rx, *rta, *rtm;
    Buf b[NHYDBUF];
} HydLoop;

typedef struct {
    PlantK pp; PlantS *ps;             /* parameters: checked copies (see PlantK) */
    ObsK op; ObsS *os;
    CtrlK cp;
    const double *knots; Py_ssize_t m; const double *K; const double *pf, *pl;
    const double *qnoise, *vnoise;     /* steps x n, or NULL */
    int64_t t_ns, dt_ns;               /* plant clock; observer's last sample time */
    int64_t obs_t_ns; int obs_has_t;
    int64_t ref_start_ns;
    /* records, steps x ..., each may be NULL */
    double *rt, *rq, *rv, *rqd, *rvd, *rad, *rtau, *rdis, *rhat, *rF, *rqt, *rpay;
    Sums *sums;
    int n;
    Py_ssize_t k;                      /* steps done */
    int error;                         /* 0 ok; 1/2 observer, 3 controller, 4 plant, 5 an
                                          observer sample not after the last, 6 knots, 7
                                          hydraulic plant state non-finite, 8 force loop */
    HydLoop hl;                        /* actuation: hydraulic (hl.on) */
} Loop;

static int hyd_loop_step(Loop *L);

static int loop_step(Loop *L)
{
    if (L->hl.on)
        return hyd_loop_step(L);
    const PlantK *pp = &L->pp;
    PlantS *ps = L->ps;
    int n = L->n;
    Py_ssize_t k = L->k;
    double q[MAXN], v[MAXN], hat[MAXN], ref[3 * MAXN], tau[MAXN], sat[MAXN], dis[MAXN];
    /* 1. plant measure() */
    plant_current_load(pp, ps, NULL);
    int payload = pp->p.payload.density > 0.0;
    for (int j = 0; j < n; j++)
        dis[j] = payload ? ps->tau_dis[j] + ps->tau_pay[j] : ps->tau_dis[j];
    for (int j = 0; j < n; j++) {
        q[j] = L->qnoise ? ps->q[j] + L->qnoise[k * n + j] : ps->q[j];
        v[j] = L->vnoise ? ps->v[j] + L->vnoise[k * n + j] : ps->v[j];
    }
    /* 2. observer update(t_k, q, v, tau_{k-1}) */
    int64_t dt_obs = L->obs_has_t ? L->t_ns - L->obs_t_ns : 0;
    if (L->obs_has_t && dt_obs <= 0) { L->error = 5; return -1; }
    int rc = obs_update_c(&L->op, L->os, dt_obs, q, v, ps->tau, hat);
    if (rc) { L->error = rc == 3 ? 5 : rc; return -1; }
    L->obs_t_ns = L->t_ns;
    L->obs_has_t = 1;
    /* 3. reference at t_k and controller */
    double ts = (double)(L->t_ns - L->ref_start_ns) * 1e-9;
    if (quintic_eval(L->knots, L->m, L->K, n, L->pf, L->pl, ts, ref)) {
        L->error = 6;  /* the knots were changed while the loop ran */
        return -1;
    }
    if (ctrl_update_c(&L->cp, q, v, ref, ref + n, ref + 2 * n, hat, tau, sat)) {
        L->error = 3;
        return -1;
    }
    /* records of step k (the measurement, before the plant moves) */
    if (L->rt) L->rt[k] = (double)L->t_ns * 1e-9;
    for (int j = 0; j < n; j++) {
        Py_ssize_t o = k * n + j;
        if (L->rq) L->rq[o] = q[j];
        if (L->rv) L->rv[o] = v[j];
        if (L->rqd) L->rqd[o] = ref[j];
        if (L->rvd) L->rvd[o] = ref[n + j];
        if (L->rad) L->rad[o] = ref[2 * n + j];
        if (L->rtau) L->rtau[o] = tau[j];
        if (L->rdis) L->rdis[o] = dis[j];
        if (L->rhat) L->rhat[o] = hat[j];
        if (L->rqt) L->rqt[o] = ps->q[j];
    }
    if (L->rF) for (int r = 0; r < 3; r++) L->rF[k * 3 + r] = ps->F[r];
    if (L->rpay) L->rpay[k] = payload_mass(pp, ps->v_d);
    if (L->sums) {
        Sums *s = L->sums;
        s->steps += 1.0;
        for (int j = 0; j < n; j++) {
            double e = ref[j] - q[j], et = ref[j] - ps->q[j];
            double d = dis[j] - hat[j], ad = fabs(dis[j]), at = fabs(tau[j]);
            s->sq_pos[j] += e * e;
            s->sq_pos_true[j] += et * et;
            s->sq_dis[j] += d * d;
            if (ad > s->max_dis[j]) s->max_dis[j] = ad;
            s->sq_tau[j] += tau[j] * tau[j];
            if (at > s->max_tau[j]) s->max_tau[j] = at;
            s->saturated[j] += sat[j];
        }
    }
    /* 4. plant step(tau_k) */
    if (plant_step_c(pp, ps, tau)) { L->error = 4; return -1; }
    L->t_ns += L->dt_ns;
    L->k = k + 1;
    return 0;
}

/*
 * One step of the hydraulic closed loop, in the order of the object loop
 * (simulator._simulate_hydraulic) and from the functions the objects call:
 * 1. plant measure (load, encoders, transducers), 2. the applied torque from the measured
 * pressures and the observer update with it, 3. reference and computed torque, 4. the force
 * loop's valve commands, 5. the hydraulic plant step.
 */
static int hyd_loop_step(Loop *L)
{
    const PlantK *pp = &L->pp;
    PlantS *ps = L->ps;
    HydLoop *H = &L->hl;
    HydS *hs = H->hs;
    int n = L->n;
    Py_ssize_t k = L->k;
    double q[MAXN], v[MAXN], hat[MAXN], ref[3 * MAXN], tau[MAXN], sat[MAXN], dis[MAXN];
    double pm[2 * MAXN], ta[MAXN], u[MAXN];
    /* 1. plant measure() */
    hyd_measure_c(pp, &H->hp, ps, hs, H->pnoise ? H->pnoise + k * 2 * n : NULL, pm);
    int payload = pp->p.payload.density > 0.0;
    for (int j = 0; j < n; j++)
        dis[j] = payload ? ps->tau_dis[j] + ps->tau_pay[j] : ps->tau_dis[j];
    for (int j = 0; j < n; j++) {
        q[j] = L->qnoise ? ps->q[j] + L->qnoise[k * n + j] : ps->q[j];
        v[j] = L->vnoise ? ps->v[j] + L->vnoise[k * n + j] : ps->v[j];
    }
    /* 2. the applied torque from the measured pressures; observer update(t_k, q, v, it) */
    force_applied_c(&H->fp, H->fs, q, v, pm, ta);
    int64_t dt_obs = L->obs_has_t ? L->t_ns - L->obs_t_ns : 0;
    if (L->obs_has_t && dt_obs <= 0) { L->error = 5; return -1; }
    int rc = obs_update_c(&L->op, L->os, dt_obs, q, v, ta, hat);
    if (rc) { L->error = rc == 3 ? 5 : rc; return -1; }
    L->obs_t_ns = L->t_ns;
    L->obs_has_t = 1;
    /* 3. reference at t_k and computed torque */
    double ts = (double)(L->t_ns - L->ref_start_ns) * 1e-9;
    if (quintic_eval(L->knots, L->m, L->K, n, L->pf, L->pl, ts, ref)) {
        L->error = 6;
        return -1;
    }
    if (ctrl_update_c(&L->cp, q, v, ref, ref + n, ref + 2 * n, hat, tau, sat)) {
        L->error = 3;
        return -1;
    }
    /* 4. the force loop's valve commands */
    if (force_update_c(&H->fp, H->fs, q, v, pm, tau, ref + n, ref + 2 * n, u)) {
        L->error = 8;
        return -1;
    }
    /* records of step k (the measurement, before the plant moves) */
    if (L->rt) L->rt[k] = (double)L->t_ns * 1e-9;
    for (int j = 0; j < n; j++) {
        Py_ssize_t o = k * n + j;
        if (L->rq) L->rq[o] = q[j];
        if (L->rv) L->rv[o] = v[j];
        if (L->rqd) L->rqd[o] = ref[j];
        if (L->rvd) L->rvd[o] = ref[n + j];
        if (L->rad) L->rad[o] = ref[2 * n + j];
        if (L->rtau) L->rtau[o] = tau[j];
        if (L->rdis) L->rdis[o] = dis[j];
        if (L->rhat) L->rhat[o] = hat[j];
        if (L->rqt) L->rqt[o] = ps->q[j];
        if (H->ru) H->ru[o] = u[j];
        if (H->rx) H->rx[o] = hs->x_v[j];
        if (H->rta) H->rta[o] = ps->tau[j];
        if (H->rtm) H->rtm[o] = ta[j];
        Py_ssize_t o2 = 2 * k * n + 2 * j;
        if (H->rp) { H->rp[o2] = pm[2 * j]; H->rp[o2 + 1] = pm[2 * j + 1]; }
        if (H->rpt) { H->rpt[o2] = hs->p_a[j]; H->rpt[o2 + 1] = hs->p_b[j]; }
    }
    if (L->rF) for (int r = 0; r < 3; r++) L->rF[k * 3 + r] = ps->F[r];
    if (L->rpay) L->rpay[k] = payload_mass(pp, ps->v_d);
    if (L->sums) {
        Sums *s = L->sums;
        s->steps += 1.0;
        for (int j = 0; j < n; j++) {
            double e = ref[j] - q[j], et = ref[j] - ps->q[j];
            double d = dis[j] - hat[j], ad = fabs(dis[j]), at = fabs(tau[j]);
            s->sq_pos[j] += e * e;
            s->sq_pos_true[j] += et * et;
            s->sq_dis[j] += d * d;
            if (ad > s->max_dis[j]) s->max_dis[j] = ad;
            s->sq_tau[j] += tau[j] * tau[j];
            if (at > s->max_tau[j]) s->max_tau[j] = at;
            s->saturated[j] += sat[j];
        }
    }
    /* 5. hydraulic plant step(u_k) */
    rc = hyd_plant_step_c(pp, &H->hp, ps, hs, u);
    if (rc) { L->error = rc == -1 ? 4 : (rc == -2 ? 7 : 8); return -1; }
    L->t_ns += L->dt_ns;
    L->k = k + 1;
    return 0;
}

#define NLOOPBUF 24  /* buffers of one simulation's dict */

/* the int d[key] in lo..hi; absent or None: an error, or *present = 0 where optional */
static int dict_int64(PyObject *d, const char *key, int64_t lo, int64_t hi, int64_t *out,
                      int *present)
{
    PyObject *x = PyDict_GetItemString(d, key);
    if (!x || x == Py_None) {
        if (present) {
            *present = 0;
            return 0;
        }
        PyErr_Format(KernelInputError, "loop needs %s", key);
        return -1;
    }
    Py_INCREF(x);  /* its __index__ may change the dict */
    int rc = get_int64(x, lo, hi, key, out);
    Py_DECREF(x);
    if (present && rc == 0)
        *present = 1;
    return rc;
}

/* the hydraulic keys of a simulation dict (all absent: ideal actuation); rows as
   loop_from_dict's, n the loop's checked joints */
static int hyd_loop_from_dict(PyObject *d, Loop *L, Py_ssize_t rows)
{
    static const char *keys[] = {"hyd_plant_p", "hyd_s", "force_p", "force_s", "pnoise",
                                 "pressure", "pressure_true", "valve", "spool", "tau_applied",
                                 "tau_measured"};
    HydLoop *H = &L->hl;
    PyObject *o[NHYDBUF];
    int rc = -1, n = L->n;
    for (int i = 0; i < NHYDBUF; i++) {
        o[i] = PyDict_GetItemString(d, keys[i]);
        if (!o[i]) o[i] = Py_None;
        Py_INCREF(o[i]);  /* ours while their buffers are taken */
    }
    if (o[0] == Py_None) {  /* ideal actuation: no hydraulic key may be given */
        for (int i = 1; i < NHYDBUF; i++)
            if (o[i] != Py_None) {
                PyErr_Format(KernelInputError, "loop has %s but no hyd_plant_p", keys[i]);
                goto out;
            }
        rc = 0;
        goto out;
    }
    if (o[1] == Py_None || o[2] == Py_None || o[3] == Py_None) {
        PyErr_SetString(KernelInputError,
                        "hydraulic loop needs hyd_plant_p, hyd_s, force_p and force_s");
        goto out;
    }
    if (hyd_plant_get(o[0], &H->hp, n) < 0 || force_get(o[2], &H->fp, n) < 0)
        goto out;
    Py_ssize_t sn = rows * n, s2;  /* rows <= ROWS_LIMIT: rows * n cannot wrap */
    if (__builtin_mul_overflow(sn, (Py_ssize_t)2, &s2)) {
        PyErr_Format(KernelInputError, "%zd rows of %d pressures are too many", rows, 2 * n);
        goto out;
    }
#define HGET(idx, need, exact, wr, name) ((PyErr_Occurred() || o[idx] == Py_None) ? NULL \
    : buf_get(o[idx], need, exact, wr, &H->b[idx], name))
    H->hs = (HydS *)HGET(1, NBLOCK(HydS), 1, 1, "hyd_s");
    H->fs = H->hs ? (ForceS *)HGET(3, NBLOCK(ForceS), 1, 1, "force_s") : NULL;
    if (!H->fs) goto out;
    H->pnoise = HGET(4, s2, 0, 0, "pnoise");
    H->rp = HGET(5, s2, 0, 1, "pressure");
    H->rpt = HGET(6, s2, 0, 1, "pressure_true");
    H->ru = HGET(7, sn, 0, 1, "valve");
    H->rx = HGET(8, sn, 0, 1, "spool");
    H->rta = HGET(9, sn, 0, 1, "tau_applied");
    H->rtm = HGET(10, sn, 0, 1, "tau_measured");
#undef HGET
    if (!PyErr_Occurred()) {
        H->on = 1;
        rc = 0;
    }
out:
    for (int i = 0; i < NHYDBUF; i++)
        Py_DECREF(o[i]);
    return rc;
}

/* one simulation's arguments as a dict (see kernels.py, FusedLoop), for `steps` steps
   writing rows up to `rows` (<= ROWS_LIMIT) */
static int loop_from_dict(PyObject *d, Loop *L, Buf *b, Py_ssize_t steps, Py_ssize_t rows)
{
    static const char *keys[] = {"plant_p", "plant_s", "obs_p", "obs_s", "ctrl_p", "knots",
                                 "K", "p_first", "p_last", "qnoise", "vnoise", "t", "q", "v",
                                 "q_d", "v_d", "a_d", "tau", "tau_dis", "tau_dis_hat", "force",
                                 "q_true", "sums", "payload"};
    PyObject *o[NLOOPBUF];
    int rc = -1;
    memset(L, 0, sizeof *L);
    /* the integers first: converting them may run user code (__index__), which then sees
       nothing of ours half-done */
    int64_t span, end;
    if (dict_int64(d, "t_ns", -TIME_LIMIT_NS, TIME_LIMIT_NS, &L->t_ns, NULL) < 0
        || dict_int64(d, "dt_ns", 1, TIME_LIMIT_NS, &L->dt_ns, NULL) < 0
        || dict_int64(d, "ref_start_ns", -TIME_LIMIT_NS, TIME_LIMIT_NS, &L->ref_start_ns,
                      NULL) < 0
        || dict_int64(d, "obs_t_ns", -TIME_LIMIT_NS, TIME_LIMIT_NS, &L->obs_t_ns,
                      &L->obs_has_t) < 0)
        return -1;
    if (__builtin_mul_overflow((int64_t)steps, L->dt_ns, &span)
        || __builtin_add_overflow(L->t_ns, span, &end) || end > TIME_LIMIT_NS) {
        PyErr_Format(KernelInputError, "t_ns + steps * dt_ns must be at most %lld",
                     (long long)TIME_LIMIT_NS);
        return -1;
    }
    for (int i = 0; i < NLOOPBUF; i++) {
        o[i] = PyDict_GetItemString(d, keys[i]);
        if (!o[i]) o[i] = Py_None;
        Py_INCREF(o[i]);  /* ours while their buffers are taken */
    }
    if (o[0] == Py_None || o[1] == Py_None || o[2] == Py_None || o[3] == Py_None
        || o[4] == Py_None) {
        PyErr_SetString(KernelInputError, "loop needs plant, observer and controller");
        goto out;
    }
    if (plant_get(o[0], &L->pp) < 0 || obs_get(o[2], &L->op) < 0 || ctrl_get(o[4], &L->cp) < 0)
        goto out;
    int n = L->pp.n;
    if (L->op.n != n || L->cp.n != n) {
        PyErr_Format(KernelInputError, "plant, observer and controller differ in joints "
                     "(%d, %d, %d)", n, L->op.n, L->cp.n);
        goto out;
    }
    L->n = n;
#define GET(idx, need, exact, wr, name) \
    ((o[idx] == Py_None) ? NULL : buf_get(o[idx], need, exact, wr, &b[idx], name))
    L->ps = (PlantS *)GET(1, NBLOCK(PlantS), 1, 1, "plant_s");
    L->os = L->ps ? (ObsS *)GET(3, NBLOCK(ObsS), 1, 1, "obs_s") : NULL;
    if (!L->os) goto out;
    L->knots = GET(5, 2, 0, 0, "knots");
    if (!L->knots) {
        if (!PyErr_Occurred()) PyErr_SetString(KernelInputError, "loop needs knots");
        goto out;
    }
    L->m = b[5].view.len / 8;
    if (!knots_ok(L->knots, L->m)) {
        PyErr_SetString(KernelInputError, knots_error);
        goto out;
    }
    Py_ssize_t size = table_size(L->m, n);
    if (size < 0) goto out;
    L->K = GET(6, size, 1, 0, "K");
    L->pf = L->K ? GET(7, n, 1, 0, "p_first") : NULL;
    L->pl = L->pf ? GET(8, n, 1, 0, "p_last") : NULL;
    if (!L->K || !L->pf || !L->pl) {
        if (!PyErr_Occurred()) PyErr_SetString(KernelInputError, "incomplete reference");
        goto out;
    }
    Py_ssize_t sn = rows * n;  /* rows <= ROWS_LIMIT: no overflow */
    L->qnoise = GET(9, sn, 0, 0, "qnoise");
    L->vnoise = GET(10, sn, 0, 0, "vnoise");
    L->rt = GET(11, rows, 0, 1, "t");
    L->rq = GET(12, sn, 0, 1, "q");
    L->rv = GET(13, sn, 0, 1, "v");
    L->rqd = GET(14, sn, 0, 1, "q_d");
    L->rvd = GET(15, sn, 0, 1, "v_d");
    L->rad = GET(16, sn, 0, 1, "a_d");
    L->rtau = GET(17, sn, 0, 1, "tau");
    L->rdis = GET(18, sn, 0, 1, "tau_dis");
    L->rhat = GET(19, sn, 0, 1, "tau_dis_hat");
    L->rF = GET(20, rows * 3, 0, 1, "force");
    L->rqt = GET(21, sn, 0, 1, "q_true");
    L->sums = (Sums *)GET(22, NBLOCK(Sums), 1, 1, "sums");
    L->rpay = GET(23, rows, 0, 1, "payload");
#undef GET
    if (!PyErr_Occurred() && hyd_loop_from_dict(d, L, rows) == 0)
        rc = 0;
out:
    for (int i = 0; i < NLOOPBUF; i++)
        Py_DECREF(o[i]);
    return rc;
}

static int loop_to_dict(PyObject *d, const Loop *L)
{
    PyObject *a = PyLong_FromLongLong(L->t_ns);
    PyObject *b = L->obs_has_t ? PyLong_FromLongLong(L->obs_t_ns) : (Py_INCREF(Py_None), Py_None);
    PyObject *c = PyLong_FromSsize_t(L->k);
    PyObject *e = PyLong_FromLong(L->error);
    int rc = (a && b && c && e && PyDict_SetItemString(d, "t_ns", a) == 0
              && PyDict_SetItemString(d, "obs_t_ns", b) == 0
              && PyDict_SetItemString(d, "done", c) == 0
              && PyDict_SetItemString(d, "error", e) == 0) ? 0 : -1;
    Py_XDECREF(a); Py_XDECREF(b); Py_XDECREF(c); Py_XDECREF(e);
    return rc;
}

/*
 * run(sims, steps, offset): step every simulation of the list `sims` (dicts) `steps` times,
 * all together (step k of every simulation, then step k+1); records are written at rows
 * offset..offset+steps-1.  Each dict gets back t_ns, obs_t_ns, done and error (0 = ok).
 * The GIL is released while the loop runs.  The list is copied first and every dict and
 * buffer is held by reference until the end, so a caller's list or dict changed meanwhile
 * (by user code or another thread) changes nothing here; parameter blocks are copies.
 */
static PyObject *py_run(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    int64_t steps, offset;
    if (check_nargs(nargs, 3, "run") < 0) return NULL;
    if (!PyList_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "run needs a list of simulations");
        return NULL;
    }
    if (get_int64(args[1], 0, ROWS_LIMIT, "steps", &steps) < 0
        || get_int64(args[2], 0, ROWS_LIMIT, "offset", &offset) < 0)
        return NULL;
    if (steps > ROWS_LIMIT - offset) {
        PyErr_Format(KernelInputError, "steps + offset must be at most %zd", ROWS_LIMIT);
        return NULL;
    }
    PyObject *sims = PyList_GetSlice(args[0], 0, PY_SSIZE_T_MAX);  /* our references */
    if (!sims) return NULL;
    Py_ssize_t ns = PyList_GET_SIZE(sims), rows = (Py_ssize_t)(offset + steps);
    Loop *loops = PyMem_Calloc(ns ? ns : 1, sizeof(Loop));
    Buf *bufs = PyMem_Calloc(ns ? ns : 1, NLOOPBUF * sizeof(Buf));
    PyObject *ret = NULL;
    Py_ssize_t ready = 0;
    if (!loops || !bufs) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t s = 0; s < ns; s++) {
        PyObject *d = PyList_GET_ITEM(sims, s);
        if (!PyDict_Check(d)) {
            PyErr_SetString(PyExc_TypeError, "each simulation must be a dict");
            goto done;
        }
        ready = s + 1;
        if (loop_from_dict(d, &loops[s], bufs + s * NLOOPBUF, (Py_ssize_t)steps, rows) < 0)
            goto done;
        loops[s].k = (Py_ssize_t)offset;
    }
    if (ns > 0) {
        Py_ssize_t active = ns;  /* stop early once every simulation has stopped */
        Py_BEGIN_ALLOW_THREADS
        for (int64_t k = 0; k < steps && active > 0; k++)
            for (Py_ssize_t s = 0; s < ns; s++)
                if (!loops[s].error && loop_step(&loops[s]) < 0)
                    active--;
        Py_END_ALLOW_THREADS
    }
    for (Py_ssize_t s = 0; s < ns; s++) {
        loops[s].k -= (Py_ssize_t)offset;
        if (loop_to_dict(PyList_GET_ITEM(sims, s), &loops[s]) < 0)
            goto done;
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    if (bufs)
        for (Py_ssize_t s = 0; s < ready; s++) {
            buf_release(bufs + s * NLOOPBUF, NLOOPBUF);
            buf_release(loops[s].hl.b, NHYDBUF);
        }
    PyMem_Free(loops);
    PyMem_Free(bufs);
    Py_DECREF(sims);
    return ret;
}

/* ---------------------------------------------------------------------------------- */
/* module                                                                               */
/* ---------------------------------------------------------------------------------- */
static PyMethodDef methods[] = {
    {"crba", (PyCFunction)(void (*)(void))py_crba, METH_FASTCALL, "crba(chain, q, out_M)"},
    {"rnea", (PyCFunction)(void (*)(void))py_rnea, METH_FASTCALL, "rnea(chain, q, v, a, out)"},
    {"nle", (PyCFunction)(void (*)(void))py_nle, METH_FASTCALL, "nle(chain, q, v, out)"},
    {"gravity", (PyCFunction)(void (*)(void))py_gravity, METH_FASTCALL,
     "gravity(chain, q, out)"},
    {"aba", (PyCFunction)(void (*)(void))py_aba, METH_FASTCALL, "aba(chain, q, v, tau, out)"},
    {"coriolis", (PyCFunction)(void (*)(void))py_coriolis, METH_FASTCALL,
     "coriolis(chain, q, v, out_C)"},
    {"tip", (PyCFunction)(void (*)(void))py_tip, METH_FASTCALL,
     "tip(chain, q, out_pos, out_J, out_R)"},
    {"momentum", (PyCFunction)(void (*)(void))py_momentum, METH_FASTCALL,
     "momentum(chain, q, v, out_p, out_CTv, out_G)"},
    {"plant_step", (PyCFunction)(void (*)(void))py_plant_step, METH_FASTCALL,
     "plant_step(P, S, tau)"},
    {"plant_step_n", (PyCFunction)(void (*)(void))py_plant_step_n, METH_FASTCALL,
     "plant_step_n(P, S, tau, n)"},
    {"plant_hold", (PyCFunction)(void (*)(void))py_plant_hold, METH_FASTCALL,
     "plant_hold(P, S)"},
    {"plant_update_load", (PyCFunction)(void (*)(void))py_plant_update_load, METH_FASTCALL,
     "plant_update_load(P, S)"},
    {"plant_load", (PyCFunction)(void (*)(void))py_plant_load, METH_FASTCALL,
     "plant_load(P, q, v, v_d, out_tau_dis, out_F) -> fill or None"},
    {"plant_accel", (PyCFunction)(void (*)(void))py_plant_accel, METH_FASTCALL,
     "plant_accel(P, q, v, v_d, tau, out_a) -> fill"},
    {"payload_torque", (PyCFunction)(void (*)(void))py_payload_torque, METH_FASTCALL,
     "payload_torque(P, q, v, v_d, a, out)"},
    {"obs_update", (PyCFunction)(void (*)(void))py_obs_update, METH_FASTCALL,
     "obs_update(P, S, dt_ns, q, v, tau, out)"},
    {"ctrl_update", (PyCFunction)(void (*)(void))py_ctrl_update, METH_FASTCALL,
     "ctrl_update(P, q, v, q_d, v_d, a_d, hat, out_tau, out_sat) -> saturated"},
    {"quintic", (PyCFunction)(void (*)(void))py_quintic, METH_FASTCALL,
     "quintic(knots, K, p_first, p_last, t, out)"},
    {"hyd_rates", (PyCFunction)(void (*)(void))py_hyd_rates, METH_FASTCALL,
     "hyd_rates(H, q, v, x, u, out_tau, out_rates, out_flow)"},
    {"hyd_torque", (PyCFunction)(void (*)(void))py_hyd_torque, METH_FASTCALL,
     "hyd_torque(H, q, v, pressure, scale, out)"},
    {"hyd_plant_step", (PyCFunction)(void (*)(void))py_hyd_plant_step, METH_FASTCALL,
     "hyd_plant_step(P, HP, S, X, u)"},
    {"hyd_plant_measure", (PyCFunction)(void (*)(void))py_hyd_plant_measure, METH_FASTCALL,
     "hyd_plant_measure(P, HP, S, X, noise_or_None, out_pressure)"},
    {"force_update", (PyCFunction)(void (*)(void))py_force_update, METH_FASTCALL,
     "force_update(F, FS, q, v, pressure, tau_d, v_d, a_d, out_u) -> saturated"},
    {"force_applied", (PyCFunction)(void (*)(void))py_force_applied, METH_FASTCALL,
     "force_applied(F, FS, q, v, pressure, out)"},
    {"run", (PyCFunction)(void (*)(void))py_run, METH_FASTCALL, "run(sims, steps, offset)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled dynamics kernels (see backhoe_dob/core/model/kernels.py)", -1, methods,
    NULL, NULL, NULL, NULL,
};

static int add_field(PyObject *d, const char *name, size_t offset, size_t size)
{
    PyObject *t = Py_BuildValue("(nn)", (Py_ssize_t)(offset / sizeof(double)),
                                (Py_ssize_t)(size / sizeof(double)));
    int rc = t ? PyDict_SetItemString(d, name, t) : -1;
    Py_XDECREF(t);
    return rc;
}

#define FIELD(d, T, f) add_field(d, #f, offsetof(T, f), sizeof(((T *)0)->f))

static PyObject *layout(void)
{
    PyObject *all = PyDict_New(), *d;
    if (!all) return NULL;
#define BLOCK(T, ...) \
    d = PyDict_New(); \
    if (!d || PyDict_SetItemString(all, #T, d) < 0) goto fail; \
    Py_DECREF(d); \
    if (add_field(d, "_size", 0, sizeof(T)) < 0) goto fail; \
    __VA_ARGS__
    BLOCK(Chain, if (FIELD(d, Chain, n) || FIELD(d, Chain, Rp) || FIELD(d, Chain, pp)
                     || FIELD(d, Chain, u) || FIELD(d, Chain, mass) || FIELD(d, Chain, lever)
                     || FIELD(d, Chain, Icom) || FIELD(d, Chain, armature)
                     || FIELD(d, Chain, tip_parent) || FIELD(d, Chain, tipR)
                     || FIELD(d, Chain, tipp) || FIELD(d, Chain, g)) goto fail;)
    BLOCK(Soil, if (FIELD(d, Soil, c0) || FIELD(d, Soil, c_cut) || FIELD(d, Soil, c_fill)
                    || FIELD(d, Soil, cb) || FIELD(d, Soil, sb) || FIELD(d, Soil, fade_depth)
                    || FIELD(d, Soil, v_eps) || FIELD(d, Soil, width)
                    || FIELD(d, Soil, bucket_volume) || FIELD(d, Soil, ng)
                    || FIELD(d, Soil, gx) || FIELD(d, Soil, gz) || FIELD(d, Soil, slope))
              goto fail;)
    BLOCK(Payload, if (FIELD(d, Payload, density) || FIELD(d, Payload, link)
                       || FIELD(d, Payload, lever) || FIELD(d, Payload, Iunit)
                       || FIELD(d, Payload, phi_w) || FIELD(d, Payload, s_hold)
                       || FIELD(d, Payload, s_empty)) goto fail;)
    BLOCK(PlantP, if (FIELD(d, PlantP, chain) || FIELD(d, PlantP, soil) || FIELD(d, PlantP, dt)
                      || FIELD(d, PlantP, rk4) || FIELD(d, PlantP, swing)
                      || FIELD(d, PlantP, payload)) goto fail;)
    BLOCK(PlantS, if (FIELD(d, PlantS, q) || FIELD(d, PlantS, v) || FIELD(d, PlantS, v_d)
                      || FIELD(d, PlantS, tau) || FIELD(d, PlantS, held)
                      || FIELD(d, PlantS, load_valid) || FIELD(d, PlantS, tau_dis)
                      || FIELD(d, PlantS, F) || FIELD(d, PlantS, fill)
                      || FIELD(d, PlantS, tau_pay) || FIELD(d, PlantS, dug)
                      || FIELD(d, PlantS, dumped)) goto fail;)
    BLOCK(ObsP, if (FIELD(d, ObsP, chain) || FIELD(d, ObsP, k0) || FIELD(d, ObsP, paper))
              goto fail;)
    BLOCK(ObsS, if (FIELD(d, ObsS, started) || FIELD(d, ObsS, dt_ns) || FIELD(d, ObsS, kappa)
                    || FIELD(d, ObsS, dt_kappa) || FIELD(d, ObsS, z) || FIELD(d, ObsS, p)
                    || FIELD(d, ObsS, beta) || FIELD(d, ObsS, hat)) goto fail;)
    BLOCK(CtrlP, if (FIELD(d, CtrlP, chain) || FIELD(d, CtrlP, kp) || FIELD(d, CtrlP, kd)
                     || FIELD(d, CtrlP, lim) || FIELD(d, CtrlP, use_dob)) goto fail;)
    BLOCK(Sums, if (FIELD(d, Sums, steps) || FIELD(d, Sums, sq_pos) || FIELD(d, Sums, sq_dis)
                    || FIELD(d, Sums, max_dis) || FIELD(d, Sums, sq_tau)
                    || FIELD(d, Sums, max_tau) || FIELD(d, Sums, saturated)
                    || FIELD(d, Sums, sq_pos_true)) goto fail;)
    BLOCK(HydAct, if (FIELD(d, HydAct, kind) || FIELD(d, HydAct, joint) || FIELD(d, HydAct, c0)
                      || FIELD(d, HydAct, c1) || FIELD(d, HydAct, c2) || FIELD(d, HydAct, l_min)
                      || FIELD(d, HydAct, stroke) || FIELD(d, HydAct, area_a)
                      || FIELD(d, HydAct, area_b) || FIELD(d, HydAct, vol_a0)
                      || FIELD(d, HydAct, vol_b0) || FIELD(d, HydAct, vgain_a)
                      || FIELD(d, HydAct, vgain_b) || FIELD(d, HydAct, k_valve)
                      || FIELD(d, HydAct, f_coulomb) || FIELD(d, HydAct, f_static)
                      || FIELD(d, HydAct, v_stribeck) || FIELD(d, HydAct, viscous)
                      || FIELD(d, HydAct, v_smooth)) goto fail;)
    BLOCK(HydP, if (FIELD(d, HydP, n_act) || FIELD(d, HydP, beta) || FIELD(d, HydP, p_tank)
                    || FIELD(d, HydP, p_supply) || FIELD(d, HydP, load_sensing)
                    || FIELD(d, HydP, ls_margin) || FIELD(d, HydP, p_relief)
                    || FIELD(d, HydP, k_relief) || FIELD(d, HydP, p_laminar2)
                    || FIELD(d, HydP, deadband) || FIELD(d, HydP, spool_order)
                    || FIELD(d, HydP, tau_v) || FIELD(d, HydP, omega_v)
                    || FIELD(d, HydP, zeta_v) || FIELD(d, HydP, leakage)
                    || FIELD(d, HydP, act)) goto fail;)
    BLOCK(HydPlantP, if (FIELD(d, HydPlantP, hyd) || FIELD(d, HydPlantP, substeps)
                         || FIELD(d, HydPlantP, substep_factor)
                         || FIELD(d, HydPlantP, stiffness_step)
                         || FIELD(d, HydPlantP, inertia_floor)
                         || FIELD(d, HydPlantP, sens_exact) || FIELD(d, HydPlantP, sens_step)
                         || FIELD(d, HydPlantP, sens_full_scale)
                         || FIELD(d, HydPlantP, sens_offset)) goto fail;)
    BLOCK(HydS, if (FIELD(d, HydS, p_a) || FIELD(d, HydS, p_b) || FIELD(d, HydS, x_v)
                    || FIELD(d, HydS, xd_v) || FIELD(d, HydS, u)
                    || FIELD(d, HydS, substeps_done)) goto fail;)
    BLOCK(ForceP, if (FIELD(d, ForceP, hyd) || FIELD(d, ForceP, force_gain)
                      || FIELD(d, ForceP, deadband_comp) || FIELD(d, ForceP, friction_scale))
              goto fail;)
    BLOCK(ForceS, if (FIELD(d, ForceS, started) || FIELD(d, ForceS, tau_prev)
                      || FIELD(d, ForceS, saturated) || FIELD(d, ForceS, force_error))
              goto fail;)
#undef BLOCK
    return all;
fail:
    Py_DECREF(all);
    return NULL;
}

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    KernelInputError = PyErr_NewException("backhoe_dob.core.model._kernels.KernelInputError",
                                          PyExc_ValueError, NULL);
    PyObject *lay = layout();
    if (!KernelInputError || !lay
        || PyModule_AddObjectRef(m, "KernelInputError", KernelInputError) < 0
        || PyModule_AddObject(m, "LAYOUT", lay) < 0
        || PyModule_AddIntConstant(m, "MAXN", MAXN) < 0
        || PyModule_AddIntConstant(m, "MAXG", MAXG) < 0
        || PyModule_AddIntConstant(m, "SUBSTEPS_MAX", SUBSTEPS_MAX) < 0
        || PyModule_AddIntConstant(m, "ABI", 1) < 0
        || PyModule_AddStringConstant(m, "SOURCE_HASH", KERNELS_SOURCE_HASH) < 0) {
        Py_XDECREF(lay);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
