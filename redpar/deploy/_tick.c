/*
 * redpar.deploy._tick — the deploy loop's tick compiled: counts -> joint angles -> end point (FK) ->
 * filtered velocity -> guards (the tracking error among them) -> SMC law (26) with a moving reference -> minimum-norm torques -> limits ->
 * DAC codes, in one METH_FASTCALL call, on the doubles of one C struct.
 *
 * This is a mirror of the plain-Python tick of redpar/deploy/controller.py (PyTickKernel), which is the
 * reference: the same operations in the same order (EncoderDecoder.update, ScalarModel.forward_kinematics,
 * VelocityFilter.update, ScalarModel.smc_torque, the output stage), compiled without floating-point
 * contraction (setup.py: -ffp-contract=off), with the same libm calls (cos, sin, exp, tanh, sqrt) and the
 * same rounding (nearbyint under the default round-to-nearest-even is Python's round()).  The test suite
 * checks the two bit for bit (tests/test_deploy_tick_kernel.py).  Where the Python raises nothing and
 * propagates IEEE values (1/0, sqrt of a negative), so does this code.
 *
 * Per tick nothing is allocated: the results go into the struct's fields, which the controller exposes as
 * attributes (member descriptors; reading one makes a float, as any Python attribute read of a float does),
 * and the three DAC codes into a list owned by the kernel, set in place from a table of preallocated int
 * objects.  The only call back into Python per tick is the region's membership test (region.contains: the
 * one definition of the region), and, for a subclass with another law, its ``command()``.
 *
 * Configuration (TickController builds it; see controller.py `_kernel_constants` for the order):
 *   _configure(consts: tuple of N_CONSTS floats, contains: callable, code_objs: tuple | None, fused: bool)
 *   _set_rows(rows: C-contiguous float64 buffer (N, 12)): the reference rows (reference.ROW_COLUMNS)
 *   _set_tolerance(e2_max: float): the square of the path tolerance [m^2] (inf: no tracking guard)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define N_ROW 12
/* per arm (8) x 3 + model (9) + decoder (1 + 3 + 3 + 3) + filter (1) + DAC (2 + 3 + 3) + tau_max (3)
 * + limits (3) + flags (8) */
#define N_CONSTS (24 + 9 + 10 + 1 + 8 + 3 + 3 + 8)

typedef struct {
    PyObject_HEAD
    /* ---- configuration */
    int configured;
    int fused;
    int has_g;
    double ax[3], ay[3], mode[3], a1[3], a2[3], b[3], gt[3], gp[3];
    double l1, l2, il1, il2, cl, h2l1, me, gx, gy;
    int bits;
    uint64_t dmask;
    int64_t dhalf;
    int64_t preload[3];
    double scale[3], offset[3];
    double fw; /* 2 pi f_c */
    long dac_half, dac_top;
    double dk[3], dkinv[3];
    double tau_max[3];
    double v2_max, res_max, sin_min;
    double e2_max; /* the path tolerance squared [m^2]; inf: no tracking guard */
    long f_sat, f_ws, f_vel, f_clo, f_sing, f_fault, f_trip, f_track;
    PyObject *contains;  /* region.contains(x, y) -> bool */
    PyObject *codes;     /* list of 3 ints, set in place */
    PyObject *code_objs; /* tuple of the ints 0 .. dac_top, or NULL (then ints are made per tick) */
    Py_buffer view;      /* the reference rows */
    int has_view;
    const double *rows;
    Py_ssize_t n_rows;
    Py_ssize_t next; /* the index of the next tick since reset / _set_rows */
    /* ---- state */
    int64_t prev[3], cnt[3];
    int primed;
    double fx, fy, dt_cached, fa;
    double g[6]; /* the current row's gains: lam1, lam2, k1, k2, beta1, beta2 */
    /* ---- the tick's values (attributes) */
    double theta1, theta2, theta3, x, y, vx, vy, residual, s1, s2;
    double tau_cmd1, tau_cmd2, tau_cmd3, tau1, tau2, tau3, min_sin;
    double xd, yd, vxd, vyd, axd, ayd;
    Py_ssize_t ref_index, tick_index;
    long flags;
    long saturation_count;
} Kernel;

static PyObject *str_command; /* interned "command" */

/* ------------------------------------------------------------------ pieces of the tick */

static void load_row(Kernel *s, Py_ssize_t k)
{
    Py_ssize_t i = k < s->n_rows ? k : s->n_rows - 1;
    const double *r = s->rows + (size_t)N_ROW * (size_t)i;
    s->xd = r[0];
    s->yd = r[1];
    s->vxd = r[2];
    s->vyd = r[3];
    s->axd = r[4];
    s->ayd = r[5];
    memcpy(s->g, r + 6, sizeof s->g);
    s->ref_index = i;
    s->tick_index = k;
}

static void zero_outputs(Kernel *s)
{
    PyObject *z = NULL;
    for (int i = 0; i < 3; i++) {
        if (s->code_objs != NULL) {
            z = PyTuple_GET_ITEM(s->code_objs, s->dac_half);
            Py_INCREF(z);
        } else {
            z = PyLong_FromLong(s->dac_half);
            if (z == NULL) {
                PyErr_Clear(); /* out of memory: keep the previous zero object (the list stays valid) */
                continue;
            }
        }
        PyList_SetItem(s->codes, i, z); /* steals z */
    }
    s->tau1 = s->tau2 = s->tau3 = 0.0;
}

/* Returns the pose guards' flags, or -1 with an exception set (the region's test raised). */
static long sense(Kernel *s, long long r1, long long r2, long long r3, double dt)
{
    /* EncoderDecoder.update: unwrap modulo 2^bits into [-2^(bits-1), 2^(bits-1)), accumulate */
    long long raw[3] = {r1, r2, r3};
    double th[3];
    for (int i = 0; i < 3; i++) {
        uint64_t d = ((uint64_t)raw[i] - (uint64_t)s->prev[i] + (uint64_t)s->dhalf) & s->dmask;
        s->cnt[i] += (int64_t)d - s->dhalf;
        s->prev[i] = raw[i];
        th[i] = s->offset[i] + s->scale[i] * (double)s->cnt[i];
    }
    s->theta1 = th[0];
    s->theta2 = th[1];
    s->theta3 = th[2];
    /* ScalarModel.forward_kinematics */
    double l1 = s->l1;
    double x1 = s->ax[0] + l1 * cos(th[0]);
    double y1 = s->ay[0] + l1 * sin(th[0]);
    double x2 = s->ax[1] + l1 * cos(th[1]);
    double y2 = s->ay[1] + l1 * sin(th[1]);
    double x3 = s->ax[2] + l1 * cos(th[2]);
    double y3 = s->ay[2] + l1 * sin(th[2]);
    double den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2));
    double x, y, res;
    if (den == 0.0) {
        x = 0.0;
        y = 0.0;
        res = INFINITY;
    } else {
        double n1 = x1 * x1 + y1 * y1;
        double n2 = x2 * x2 + y2 * y2;
        double n3 = x3 * x3 + y3 * y3;
        x = (n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)) / den;
        y = (n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)) / den;
        double dx = x - x1;
        double dy = y - y1;
        res = fabs(sqrt(dx * dx + dy * dy) - s->l2);
    }
    s->x = x;
    s->y = y;
    s->residual = res;
    /* VelocityFilter.update */
    if (!s->primed || dt <= 0.0) {
        s->primed = 1;
        s->fx = x;
        s->fy = y;
    } else {
        if (dt != s->dt_cached) {
            s->dt_cached = dt;
            s->fa = exp(-s->fw * dt);
        }
        double a = s->fa;
        double bb = (1.0 - a) / dt;
        s->vx = a * s->vx + bb * (x - s->fx);
        s->vy = a * s->vy + bb * (y - s->fy);
        s->fx = x;
        s->fy = y;
    }
    /* the pose guards */
    long flags = 0;
    if (!(res <= s->res_max))
        flags |= s->f_clo;
    PyObject *argv[2];
    argv[0] = PyFloat_FromDouble(x);
    argv[1] = PyFloat_FromDouble(y);
    if (argv[0] == NULL || argv[1] == NULL) {
        Py_XDECREF(argv[0]);
        Py_XDECREF(argv[1]);
        return -1;
    }
    PyObject *in = PyObject_Vectorcall(s->contains, argv, 2, NULL);
    Py_DECREF(argv[0]);
    Py_DECREF(argv[1]);
    if (in == NULL)
        return -1;
    int inside = PyObject_IsTrue(in);
    Py_DECREF(in);
    if (inside < 0)
        return -1;
    if (!inside)
        flags |= s->f_ws;
    if (s->vx * s->vx + s->vy * s->vy > s->v2_max)
        flags |= s->f_vel;
    double ex = x - s->xd;
    double ey = y - s->yd;
    if (ex * ex + ey * ey > s->e2_max)
        flags |= s->f_track;
    return flags;
}

/* ScalarModel.smc_torque at the estimate and the current row: sets s1, s2, min_sin; tau out. */
static void smc(Kernel *s, double *tau)
{
    double x = s->x, y = s->y, vx = s->vx, vy = s->vy;
    double lam1 = s->g[0], lam2 = s->g[1], k1 = s->g[2], k2 = s->g[3], b1 = s->g[4], b2 = s->g[5];
    double ex = x - s->xd;
    double ey = y - s->yd;
    double edx = vx - s->vxd;
    double edy = vy - s->vyd;
    double s1 = lam1 * ex + edx;
    double s2 = lam2 * ey + edy;
    double wx = s->vxd - lam1 * ex;
    double wy = s->vyd - lam2 * ey;
    double rax = s->axd - lam1 * edx;
    double ray = s->ayd - lam2 * edy;
    double l1 = s->l1, l2 = s->l2, il1 = s->il1, il2 = s->il2, cl = s->cl, h2l1 = s->h2l1;
    double gx = s->gx, gy = s->gy;
    double fx = 0.0, fy = 0.0, g00 = 0.0, g01 = 0.0, g11 = 0.0;
    double jrows[6];
    double min_sin = INFINITY;
    for (int i = 0; i < 3; i++) {
        double rx = x - s->ax[i];
        double ry = y - s->ay[i];
        double d2 = rx * rx + ry * ry;
        double inv_d2 = 1.0 / d2;
        double cg = (d2 + cl) * h2l1 * inv_d2;
        double sg = s->mode[i] * sqrt(inv_d2 - cg * cg);
        double vvx = cg * rx - sg * ry;
        double vvy = cg * ry + sg * rx;
        double uux = (rx - l1 * vvx) * il2;
        double uuy = (ry - l1 * vvy) * il2;
        double sa = -sg * d2 * il2;
        double ca = (cg * d2 - l1) * il2;
        double asa = sa >= 0.0 ? sa : -sa;
        if (asa < min_sin)
            min_sin = asa;
        double inv_s = 1.0 / sa;
        double kt = inv_s * il1;
        double kp = -inv_s * il2;
        double jx = uux * kt;
        double jy = uuy * kt;
        double px = vvx * kp;
        double py = vvy * kp;
        jrows[i] = jx;
        jrows[i + 3] = jy;
        g00 += jx * jx;
        g01 += jx * jy;
        g11 += jy * jy;
        double th_d = jx * vx + jy * vy;
        double ps_d = px * vx + py * vy;
        double th_w = jx * wx + jy * wy;
        double ps_w = px * wx + py * wy;
        double th_a = jx * rax + jy * ray;
        double ps_a = px * rax + py * ray;
        double tt = th_d * th_w;
        double pp = ps_d * ps_w;
        double jdw = (l1 * ca * tt + l2 * pp) * kt;
        double pdw = (l1 * tt + l2 * ca * pp) * kp;
        double bc = s->b[i] * ca;
        double bs = s->b[i] * sa;
        double ut = jdw + th_a;
        double up = pdw + ps_a;
        double bt = s->a1[i] * ut + bc * up - bs * ps_d * ps_w;
        double bp = bc * ut + s->a2[i] * up + bs * th_d * th_w;
        if (s->has_g) {
            bt -= s->gt[i] * (vvx * gy - vvy * gx);
            bp -= s->gp[i] * (uux * gy - uuy * gx);
        }
        fx += jx * bt + px * bp;
        fy += jy * bt + py * bp;
    }
    double me = s->me;
    if (me != 0.0) {
        fx += me * rax - me * gx;
        fy += me * ray - me * gy;
    }
    fx -= k1 * tanh(b1 * s1);
    fy -= k2 * tanh(b2 * s2);
    double inv_det = 1.0 / (g00 * g11 - g01 * g01);
    double q0 = (g11 * fx - g01 * fy) * inv_det;
    double q1 = (g00 * fy - g01 * fx) * inv_det;
    tau[0] = jrows[0] * q0 + jrows[3] * q1;
    tau[1] = jrows[1] * q0 + jrows[4] * q1;
    tau[2] = jrows[2] * q0 + jrows[5] * q1;
    s->s1 = s1;
    s->s2 = s2;
    s->min_sin = min_sin;
}

static long clip_code(long c, long top) { return c < 0 ? 0 : (c > top ? top : c); }

/* The output stage: guards on the torque, limits, codes.  Returns the flags. */
static long output(Kernel *s, double tc1, double tc2, double tc3)
{
    s->tau_cmd1 = tc1;
    s->tau_cmd2 = tc2;
    s->tau_cmd3 = tc3;
    long flags = 0;
    if (!(s->min_sin >= s->sin_min))
        flags |= s->f_sing;
    if (!(isfinite(tc1) && isfinite(tc2) && isfinite(tc3)))
        flags |= s->f_fault;
    if (flags & s->f_trip) {
        s->flags = flags;
        zero_outputs(s);
        return flags;
    }
    double tc[3] = {tc1, tc2, tc3};
    for (int i = 0; i < 3; i++) {
        double m = s->tau_max[i];
        if (tc[i] > m) {
            tc[i] = m;
            flags |= s->f_sat;
        } else if (tc[i] < -m) {
            tc[i] = -m;
            flags |= s->f_sat;
        }
    }
    if (flags)
        s->saturation_count += 1;
    long half = s->dac_half, top = s->dac_top;
    double *taus[3] = {&s->tau1, &s->tau2, &s->tau3};
    for (int i = 0; i < 3; i++) {
        long c = clip_code(half + (long)nearbyint(tc[i] * s->dk[i]), top);
        PyObject *o;
        if (s->code_objs != NULL) {
            o = PyTuple_GET_ITEM(s->code_objs, c);
            Py_INCREF(o);
        } else {
            o = PyLong_FromLong(c);
        }
        if (o != NULL)
            PyList_SetItem(s->codes, i, o);
        else
            PyErr_Clear();
        *taus[i] = (double)(c - half) * s->dkinv[i];
    }
    s->flags = flags;
    return flags;
}

/* ------------------------------------------------------------------ methods */

static int check_ready(Kernel *s)
{
    if (!s->configured || s->rows == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "tick kernel used before _configure() and _set_rows()");
        return -1;
    }
    return 0;
}

static int parse_counts(PyObject *const *args, long long *r, double *dt)
{
    for (int i = 0; i < 3; i++) {
        r[i] = PyLong_AsLongLong(args[i]);
        if (r[i] == -1 && PyErr_Occurred())
            return -1;
    }
    *dt = PyFloat_AsDouble(args[3]);
    if (*dt == -1.0 && PyErr_Occurred())
        return -1;
    return 0;
}

static int call_command(Kernel *s, double *tc)
{
    PyObject *res = PyObject_CallMethodNoArgs((PyObject *)s, str_command);
    if (res == NULL)
        return -1;
    PyObject *seq = PySequence_Fast(res, "command() must return 3 torques");
    Py_DECREF(res);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != 3) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_TypeError, "command() must return 3 torques");
        return -1;
    }
    for (int i = 0; i < 3; i++) {
        tc[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (tc[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

static PyObject *Kernel_step(Kernel *s, PyObject *const *args, Py_ssize_t nargs)
{
    long long r[3];
    double dt, tc[3];
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "step() takes 4 arguments (r1, r2, r3, dt), got %zd", nargs);
        return NULL;
    }
    if (check_ready(s) < 0 || parse_counts(args, r, &dt) < 0)
        return NULL;
    Py_ssize_t k = s->next;
    s->next = k + 1;
    load_row(s, k);
    long flags = sense(s, r[0], r[1], r[2], dt);
    if (flags < 0)
        return NULL;
    if (flags) { /* closure, region or speed: no law at a pose that cannot be trusted */
        s->flags = flags;
        zero_outputs(s);
        return PyLong_FromLong(flags);
    }
    if (s->fused)
        smc(s, tc);
    else if (call_command(s, tc) < 0)
        return NULL;
    return PyLong_FromLong(output(s, tc[0], tc[1], tc[2]));
}

static PyObject *Kernel_sense(Kernel *s, PyObject *const *args, Py_ssize_t nargs)
{
    long long r[3];
    double dt;
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "sense() takes 4 arguments (r1, r2, r3, dt), got %zd", nargs);
        return NULL;
    }
    if (check_ready(s) < 0 || parse_counts(args, r, &dt) < 0)
        return NULL;
    long flags = sense(s, r[0], r[1], r[2], dt);
    return flags < 0 ? NULL : PyLong_FromLong(flags);
}

static PyObject *Kernel_law(Kernel *s, PyObject *Py_UNUSED(ignored))
{
    double tc[3];
    if (check_ready(s) < 0)
        return NULL;
    smc(s, tc);
    return Py_BuildValue("(ddd)", tc[0], tc[1], tc[2]);
}

static PyObject *Kernel_output(Kernel *s, PyObject *const *args, Py_ssize_t nargs)
{
    double tc[3];
    if (nargs != 3) {
        PyErr_Format(PyExc_TypeError, "output() takes 3 arguments (tc1, tc2, tc3), got %zd", nargs);
        return NULL;
    }
    if (check_ready(s) < 0)
        return NULL;
    for (int i = 0; i < 3; i++) {
        tc[i] = PyFloat_AsDouble(args[i]);
        if (tc[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    return PyLong_FromLong(output(s, tc[0], tc[1], tc[2]));
}

static void reset_state(Kernel *s)
{
    for (int i = 0; i < 3; i++) {
        s->prev[i] = s->preload[i];
        s->cnt[i] = 0;
    }
    s->primed = 0;
    s->fx = s->fy = s->vx = s->vy = 0.0;
    s->dt_cached = -1.0;
    s->fa = 0.0;
    zero_outputs(s);
    s->theta1 = s->theta2 = s->theta3 = 0.0;
    s->x = s->y = 0.0;
    s->residual = s->s1 = s->s2 = 0.0;
    s->tau_cmd1 = s->tau_cmd2 = s->tau_cmd3 = 0.0;
    s->min_sin = 1.0;
    s->flags = 0;
    s->next = 0;
    load_row(s, 0);
}

static PyObject *Kernel_reset(Kernel *s, PyObject *Py_UNUSED(ignored))
{
    if (check_ready(s) < 0)
        return NULL;
    reset_state(s);
    Py_RETURN_NONE;
}

static PyObject *Kernel_advance_reference(Kernel *s, PyObject *arg)
{
    Py_ssize_t n = PyLong_AsSsize_t(arg);
    if (n == -1 && PyErr_Occurred())
        return NULL;
    if (n < 0) {
        PyErr_SetString(PyExc_ValueError, "advance_reference: n must be >= 0");
        return NULL;
    }
    if (check_ready(s) < 0)
        return NULL;
    s->next = (s->next > PY_SSIZE_T_MAX - n) ? PY_SSIZE_T_MAX : s->next + n;
    Py_RETURN_NONE;
}

static PyObject *Kernel_configure(Kernel *s, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "_configure(consts, contains, code_objs, fused)");
        return NULL;
    }
    PyObject *consts = args[0], *contains = args[1], *code_objs = args[2];
    if (!PyTuple_Check(consts) || PyTuple_GET_SIZE(consts) != N_CONSTS) {
        PyErr_Format(PyExc_ValueError, "_configure: consts must be a tuple of %d floats", N_CONSTS);
        return NULL;
    }
    if (!PyCallable_Check(contains)) {
        PyErr_SetString(PyExc_TypeError, "_configure: contains must be callable");
        return NULL;
    }
    double c[N_CONSTS];
    for (int i = 0; i < N_CONSTS; i++) {
        c[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(consts, i));
        if (c[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    int fused = PyObject_IsTrue(args[3]);
    if (fused < 0)
        return NULL;
    const double *p = c;
    for (int i = 0; i < 3; i++, p += 8) {
        s->ax[i] = p[0];
        s->ay[i] = p[1];
        s->mode[i] = p[2];
        s->a1[i] = p[3];
        s->a2[i] = p[4];
        s->b[i] = p[5];
        s->gt[i] = p[6];
        s->gp[i] = p[7];
    }
    s->l1 = p[0];
    s->l2 = p[1];
    s->il1 = p[2];
    s->il2 = p[3];
    s->cl = p[4];
    s->h2l1 = p[5];
    s->me = p[6];
    s->gx = p[7];
    s->gy = p[8];
    s->has_g = (s->gx != 0.0 || s->gy != 0.0);
    p += 9;
    int bits = (int)p[0];
    /* the constants travel as doubles: counters up to 53 bits keep their preload values exact */
    if (!(p[0] == (double)bits && bits >= 2 && bits <= 53)) {
        PyErr_SetString(PyExc_ValueError, "_configure: counter bits must be an integer in [2, 53]");
        return NULL;
    }
    s->bits = bits;
    s->dmask = (((uint64_t)1) << bits) - 1;
    s->dhalf = ((int64_t)1) << (bits - 1);
    for (int i = 0; i < 3; i++) {
        s->preload[i] = (int64_t)p[1 + i];
        s->scale[i] = p[4 + i];
        s->offset[i] = p[7 + i];
    }
    p += 10;
    s->fw = p[0];
    p += 1;
    s->dac_half = (long)p[0];
    s->dac_top = (long)p[1];
    if (!(s->dac_top >= s->dac_half && s->dac_half >= 1)) {
        PyErr_SetString(PyExc_ValueError, "_configure: bad DAC codes");
        return NULL;
    }
    for (int i = 0; i < 3; i++) {
        s->dk[i] = p[2 + i];
        s->dkinv[i] = p[5 + i];
    }
    p += 8;
    for (int i = 0; i < 3; i++)
        s->tau_max[i] = p[i];
    p += 3;
    s->v2_max = p[0];
    s->res_max = p[1];
    s->sin_min = p[2];
    p += 3;
    s->f_sat = (long)p[0];
    s->f_ws = (long)p[1];
    s->f_vel = (long)p[2];
    s->f_clo = (long)p[3];
    s->f_sing = (long)p[4];
    s->f_fault = (long)p[5];
    s->f_trip = (long)p[6];
    s->f_track = (long)p[7];
    s->e2_max = INFINITY;
    if (code_objs != Py_None) {
        if (!PyTuple_Check(code_objs) || PyTuple_GET_SIZE(code_objs) != s->dac_top + 1) {
            PyErr_SetString(PyExc_ValueError, "_configure: code_objs must be the tuple of codes 0 .. top");
            return NULL;
        }
        Py_INCREF(code_objs);
        Py_XSETREF(s->code_objs, code_objs);
    } else {
        Py_CLEAR(s->code_objs);
    }
    Py_INCREF(contains);
    Py_XSETREF(s->contains, contains);
    if (s->codes == NULL) {
        s->codes = PyList_New(3);
        if (s->codes == NULL)
            return NULL;
        for (int i = 0; i < 3; i++) {
            PyObject *z = PyLong_FromLong(s->dac_half);
            if (z == NULL)
                return NULL;
            PyList_SET_ITEM(s->codes, i, z);
        }
    }
    s->fused = fused;
    s->saturation_count = 0;
    s->configured = 1;
    if (s->rows != NULL)
        reset_state(s);
    Py_RETURN_NONE;
}

static PyObject *Kernel_set_rows(Kernel *s, PyObject *arg)
{
    Py_buffer v;
    if (PyObject_GetBuffer(arg, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    const char *f = v.format;
    int fmt_ok = f != NULL && (strcmp(f, "d") == 0 || strcmp(f, "<d") == 0 || strcmp(f, "=d") == 0);
    if (!fmt_ok || v.itemsize != 8 || v.ndim != 2 || v.shape[1] != N_ROW || v.shape[0] < 1) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_ValueError, "_set_rows: expected a C-contiguous float64 array (N >= 1, 12)");
        return NULL;
    }
    if (s->has_view)
        PyBuffer_Release(&s->view);
    s->view = v;
    s->has_view = 1;
    s->rows = (const double *)v.buf;
    s->n_rows = v.shape[0];
    s->next = 0;
    load_row(s, 0);
    Py_RETURN_NONE;
}

static PyObject *Kernel_set_tolerance(Kernel *s, PyObject *arg)
{
    double e2 = PyFloat_AsDouble(arg);
    if (e2 == -1.0 && PyErr_Occurred())
        return NULL;
    if (!(e2 > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "_set_tolerance: the squared path tolerance must be > 0 (inf: none)");
        return NULL;
    }
    s->e2_max = e2;
    Py_RETURN_NONE;
}

static int Kernel_traverse(Kernel *s, visitproc visit, void *arg)
{
    Py_VISIT(s->contains);
    Py_VISIT(s->codes);
    Py_VISIT(s->code_objs);
    if (s->has_view)
        Py_VISIT(s->view.obj);
    return 0;
}

static int Kernel_clear(Kernel *s)
{
    Py_CLEAR(s->contains);
    Py_CLEAR(s->codes);
    Py_CLEAR(s->code_objs);
    if (s->has_view) {
        s->has_view = 0;
        s->rows = NULL;
        s->n_rows = 0;
        PyBuffer_Release(&s->view);
    }
    s->configured = 0;
    return 0;
}

static void Kernel_dealloc(Kernel *s)
{
    PyObject_GC_UnTrack(s);
    Kernel_clear(s);
    Py_TYPE(s)->tp_free((PyObject *)s);
}

static PyMethodDef Kernel_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Kernel_step, METH_FASTCALL,
     "step(r1, r2, r3, dt) -> flags: one tick from raw counter readings (the reference advances one row)."},
    {"sense", (PyCFunction)(void (*)(void))Kernel_sense, METH_FASTCALL,
     "sense(r1, r2, r3, dt) -> flags: counts -> angles -> FK -> velocity, and the pose guards."},
    {"law", (PyCFunction)Kernel_law, METH_NOARGS,
     "law() -> (tau1, tau2, tau3): the SMC law at the estimate and the current reference row."},
    {"output", (PyCFunction)(void (*)(void))Kernel_output, METH_FASTCALL,
     "output(tc1, tc2, tc3) -> flags: torque guards, limits and the DAC codes."},
    {"reset", (PyCFunction)Kernel_reset, METH_NOARGS,
     "reset(): forget the history (counters, filter, reference index); outputs zero."},
    {"advance_reference", (PyCFunction)Kernel_advance_reference, METH_O,
     "advance_reference(n): skip n rows of the reference (e.g. for n missed deadlines)."},
    {"_configure", (PyCFunction)(void (*)(void))Kernel_configure, METH_FASTCALL,
     "_configure(consts, contains, code_objs, fused): the constants (see controller._kernel_constants)."},
    {"_set_rows", (PyCFunction)Kernel_set_rows, METH_O,
     "_set_rows(rows): the reference rows, a C-contiguous float64 array (N, 12); restarts at row 0."},
    {"_set_tolerance", (PyCFunction)Kernel_set_tolerance, METH_O,
     "_set_tolerance(e2_max): the path tolerance squared [m^2] (inf: no tracking guard)."},
    {NULL, NULL, 0, NULL},
};

#define DBL(name, doc) {#name, T_DOUBLE, offsetof(Kernel, name), 0, doc}
static PyMemberDef Kernel_members[] = {
    DBL(theta1, "joint angle 1 [rad]"),
    DBL(theta2, "joint angle 2 [rad]"),
    DBL(theta3, "joint angle 3 [rad]"),
    DBL(x, "end point x [m]"),
    DBL(y, "end point y [m]"),
    DBL(vx, "velocity estimate x [m/s]"),
    DBL(vy, "velocity estimate y [m/s]"),
    DBL(residual, "closure residual [m]"),
    DBL(s1, "sliding variable 1 [m/s]"),
    DBL(s2, "sliding variable 2 [m/s]"),
    DBL(tau_cmd1, "commanded torque 1 before limits [N m]"),
    DBL(tau_cmd2, "commanded torque 2 before limits [N m]"),
    DBL(tau_cmd3, "commanded torque 3 before limits [N m]"),
    DBL(tau1, "torque of code 1 [N m]"),
    DBL(tau2, "torque of code 2 [N m]"),
    DBL(tau3, "torque of code 3 [N m]"),
    DBL(min_sin, "min |sin alpha_i|"),
    {"xd", T_DOUBLE, offsetof(Kernel, xd), READONLY, "reference x of this tick [m]"},
    {"yd", T_DOUBLE, offsetof(Kernel, yd), READONLY, "reference y of this tick [m]"},
    {"vxd", T_DOUBLE, offsetof(Kernel, vxd), READONLY, "reference velocity x [m/s]"},
    {"vyd", T_DOUBLE, offsetof(Kernel, vyd), READONLY, "reference velocity y [m/s]"},
    {"axd", T_DOUBLE, offsetof(Kernel, axd), READONLY, "reference acceleration x [m/s^2]"},
    {"ayd", T_DOUBLE, offsetof(Kernel, ayd), READONLY, "reference acceleration y [m/s^2]"},
    {"ref_index", T_PYSSIZET, offsetof(Kernel, ref_index), READONLY, "the reference row of this tick"},
    {"tick_index", T_PYSSIZET, offsetof(Kernel, tick_index), READONLY, "ticks since the reference started"},
    {"flags", T_LONG, offsetof(Kernel, flags), 0, "this tick's safety flags"},
    {"saturation_count", T_LONG, offsetof(Kernel, saturation_count), 0, "ticks with a clipped torque"},
    {"codes", T_OBJECT_EX, offsetof(Kernel, codes), READONLY, "the 3 DAC codes to write (list, in place)"},
    {NULL, 0, 0, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "redpar.deploy._tick.Kernel",
    .tp_doc = PyDoc_STR("The compiled deploy tick (redpar/deploy/_tick.c); base of TickController."),
    .tp_basicsize = sizeof(Kernel),
    .tp_itemsize = 0,
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE | Py_TPFLAGS_HAVE_GC,
    .tp_new = PyType_GenericNew,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_traverse = (traverseproc)Kernel_traverse,
    .tp_clear = (inquiry)Kernel_clear,
    .tp_methods = Kernel_methods,
    .tp_members = Kernel_members,
};

static struct PyModuleDef tick_module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "redpar.deploy._tick",
    .m_doc = "The deploy tick compiled (see redpar/deploy/controller.py, PyTickKernel: its Python mirror).",
    .m_size = -1,
};

PyMODINIT_FUNC PyInit__tick(void)
{
    if (PyType_Ready(&KernelType) < 0)
        return NULL;
    str_command = PyUnicode_InternFromString("command");
    if (str_command == NULL)
        return NULL;
    PyObject *m = PyModule_Create(&tick_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject *)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "N_CONSTS", N_CONSTS) < 0 || PyModule_AddIntConstant(m, "N_ROW", N_ROW) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
