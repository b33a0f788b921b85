/*
 * VendorPlant: a small engine-maker style plant FMU (FMI 2.0 co-simulation), written in C
 * against the FMI 2.0 headers that fmpy ships. It is NOT built with pythonfmu and uses
 * its own naming and units, so that the co-simulation master must map its ports.
 *
 * Model (three masses, SI inside):
 *   crank group  J_c w_c' = sum_n T_n(theta_n) - T_fr - K_s (p_c - p_f) - C_s (w_c - w_f)
 *   flywheel     J_f w_f' = K_s (p_c - p_f) + C_s (w_c - w_f) - K_c (p_f - p_g) - C_c (w_f - w_g)
 *   generator    J_g w_g' = K_c (p_f - p_g) + C_c (w_f - w_g) - K_e (p_g - p_e(t)) - c_e (w_g - w_s)
 * with the grid angle p_e(t) = w_s t + p_e0. Cylinder n: theta_n = p_c - tdc_n, gas torque
 * T_n = T_mot(theta_n) + m_n T_comb(theta_n) from the table file, fuel per cycle
 * m_n = g_n k (u_n - u_dead)^+ (g_n: the cylinder's own fuel gain, unequal cylinders).
 * Classical RK4 with `Substeps` internal steps per communication step.
 *
 * Ports (value references):
 *   inputs   1..N     Cyl<n>_InjDur      [ms]  injection duration of cylinder n
 *   outputs  101      FW_Angle           [deg] absolute flywheel angle (0 = cylinder 1 TDC)
 *            102      FW_Speed           [rpm]
 *            103      GEN_Angle          [deg]
 *            104      GEN_Speed          [rpm]
 *            200+n    Cyl<n>_Wi          [kJ]  indicated work per cycle at the current fuel
 *   parameter 300     Substeps           Integer, fixed
 *
 * resources/plant_data.txt: "key value..." lines (see build.py; u_start_ms is the start
 * value of every Cyl<n>_InjDur in modelDescription.xml), then "table <n>" and n
 * lines "theta_deg T_mot_Nm T_comb_Nm_per_kg" on a uniform grid over one cycle [-180, 540).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_CYL 20
#define VR_FW_ANGLE 101
#define VR_FW_SPEED 102
#define VR_GEN_ANGLE 103
#define VR_GEN_SPEED 104
#define VR_WI 200
#define VR_SUBSTEPS 300
#define PI 3.14159265358979323846
#define RPM (30.0 / PI)   /* rad/s -> rpm */
#define DEG (180.0 / PI)  /* rad -> deg */

typedef struct {
    int n_cyl, n_table;
    double J_c, J_f, J_g, K_s, C_s, K_c, C_c, K_e, C_e, w_s, T_fr;
    double inj_rate, inj_dead, W_mot, W_comb, u_start_ms;
    double gain[MAX_CYL], tdc[MAX_CYL];
    double theta0, dtheta;     /* table start and spacing [rad] */
    double *T_mot, *T_comb;    /* n_table values */
} PlantData;

typedef struct {
    double x[6];               /* p_c, p_f, p_g, w_c, w_f, w_g */
    double time, p_e0;
    double u_ms[MAX_CYL];
} PlantState;

typedef struct {
    PlantData d;
    PlantState s;
    int substeps, initialized;
    char instance[256];
    fmi2CallbackFunctions cb;
} Plant;

static void logmsg(Plant *p, fmi2Status status, const char *text) {
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->instance, status,
                                   status == fmi2OK ? "logAll" : "logStatusError", "%s", text);
}

static int read_data(Plant *p, const char *path, char *err, size_t n_err) {
    FILE *f = fopen(path, "r");
    char key[64];
    PlantData *d = &p->d;
    if (!f) { snprintf(err, n_err, "cannot open %s", path); return 0; }
    memset(d, 0, sizeof *d);
    while (fscanf(f, "%63s", key) == 1) {
        if (key[0] == '#') { int c; while ((c = fgetc(f)) != '\n' && c != EOF) {} continue; }
#define NUM(name, field) if (!strcmp(key, name)) { if (fscanf(f, "%lf", &d->field) != 1) goto bad; continue; }
        NUM("J_crank", J_c) NUM("J_flywheel", J_f) NUM("J_generator", J_g)
        NUM("K_shaft", K_s) NUM("C_shaft", C_s) NUM("K_coupling", K_c) NUM("C_coupling", C_c)
        NUM("K_grid", K_e) NUM("C_grid", C_e) NUM("omega_sync", w_s) NUM("T_friction", T_fr)
        NUM("injector_rate", inj_rate) NUM("injector_dead", inj_dead)
        NUM("work_motored", W_mot) NUM("work_comb", W_comb) NUM("u_start_ms", u_start_ms)
#undef NUM
        if (!strcmp(key, "n_cyl")) {
            if (fscanf(f, "%d", &d->n_cyl) != 1 || d->n_cyl < 1 || d->n_cyl > MAX_CYL) goto bad;
            continue;
        }
        if (!strcmp(key, "fuel_gain") || !strcmp(key, "tdc_deg")) {
            double *dst = key[0] == 'f' ? d->gain : d->tdc;
            for (int i = 0; i < d->n_cyl; i++) if (fscanf(f, "%lf", &dst[i]) != 1) goto bad;
            if (key[0] == 't') for (int i = 0; i < d->n_cyl; i++) d->tdc[i] /= DEG;
            continue;
        }
        if (!strcmp(key, "table")) {
            double th;
            if (fscanf(f, "%d", &d->n_table) != 1 || d->n_table < 10) goto bad;
            d->T_mot = malloc(sizeof(double) * d->n_table);
            d->T_comb = malloc(sizeof(double) * d->n_table);
            for (int i = 0; i < d->n_table; i++) {
                if (fscanf(f, "%lf %lf %lf", &th, &d->T_mot[i], &d->T_comb[i]) != 3) goto bad;
                if (i == 0) d->theta0 = th / DEG;
            }
            d->dtheta = 4.0 * PI / d->n_table;
            continue;
        }
        snprintf(err, n_err, "%s: unknown key '%s'", path, key);
        fclose(f);
        return 0;
    }
    fclose(f);
    if (!d->T_mot || !(d->J_c > 0 && d->J_f > 0 && d->J_g > 0 && d->w_s > 0)) {
        snprintf(err, n_err, "%s: missing table or non-positive inertia/speed", path);
        return 0;
    }
    return 1;
bad:
    snprintf(err, n_err, "%s: bad value after '%s'", path, key);
    fclose(f);
    return 0;
}

static double fuel_kg(const PlantData *d, const PlantState *s, int n) {
    double u = s->u_ms[n] * 1e-3 - d->inj_dead;
    return u > 0.0 ? d->gain[n] * d->inj_rate * u : 0.0;
}

static double table(const double *y, const PlantData *d, double theta) {
    double a = fmod(theta - d->theta0, 4.0 * PI);
    if (a < 0) a += 4.0 * PI;
    double pos = a / d->dtheta;
    int i = (int)pos;
    double w = pos - i;
    if (i >= d->n_table) { i = d->n_table - 1; w = 0.0; }
    return y[i] * (1.0 - w) + y[(i + 1) % d->n_table] * w;
}

static double mean_torque(const PlantData *d, const PlantState *s) {
    double work = 0.0;
    for (int n = 0; n < d->n_cyl; n++) work += d->W_mot + fuel_kg(d, s, n) * d->W_comb;
    return work / (4.0 * PI) - d->T_fr;
}

static void rhs(const Plant *p, double t, const double *x, const double *m, double *dx) {
    const PlantData *d = &p->d;
    double T_gas = 0.0;
    for (int n = 0; n < d->n_cyl; n++) {
        double th = x[0] - d->tdc[n];
        T_gas += table(d->T_mot, d, th) + m[n] * table(d->T_comb, d, th);
    }
    double shaft = d->K_s * (x[0] - x[1]) + d->C_s * (x[3] - x[4]);
    double coupling = d->K_c * (x[1] - x[2]) + d->C_c * (x[4] - x[5]);
    double grid = d->K_e * (x[2] - (d->w_s * t + p->s.p_e0)) + d->C_e * (x[5] - d->w_s);
    dx[0] = x[3]; dx[1] = x[4]; dx[2] = x[5];
    dx[3] = (T_gas - d->T_fr - shaft) / d->J_c;
    dx[4] = (shaft - coupling) / d->J_f;
    dx[5] = (coupling - grid) / d->J_g;
}

static void advance(Plant *p, double h) {
    double m[MAX_CYL], k1[6], k2[6], k3[6], k4[6], y[6];
    int ns = p->substeps;
    double dt = h / ns, t = p->s.time;
    double *x = p->s.x;
    for (int n = 0; n < p->d.n_cyl; n++) m[n] = fuel_kg(&p->d, &p->s, n);
    for (int k = 0; k < ns; k++, t = p->s.time + k * dt) {
        rhs(p, t, x, m, k1);
        for (int i = 0; i < 6; i++) y[i] = x[i] + 0.5 * dt * k1[i];
        rhs(p, t + 0.5 * dt, y, m, k2);
        for (int i = 0; i < 6; i++) y[i] = x[i] + 0.5 * dt * k2[i];
        rhs(p, t + 0.5 * dt, y, m, k3);
        for (int i = 0; i < 6; i++) y[i] = x[i] + dt * k3[i];
        rhs(p, t + dt, y, m, k4);
        for (int i = 0; i < 6; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

/* steady state at the current injection: synchronous speed, static twists */
static void equilibrium(Plant *p) {
    const PlantData *d = &p->d;
    double T = mean_torque(d, &p->s);
    double *x = p->s.x;
    x[1] = 0.0;
    x[0] = T / d->K_s;
    x[2] = -T / d->K_c;
    x[3] = x[4] = x[5] = d->w_s;
    p->s.p_e0 = x[2] - T / d->K_e - d->w_s * p->s.time;
}

/* ---------------------------------------------------------------- FMI 2.0 */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)guid; (void)visible; (void)logging;
    Plant *p = calloc(1, sizeof(Plant));
    char path[4096], err[4400];
    const char *loc = resources ? resources : "";
    if (!p) return NULL;
    p->cb = *cb;
    snprintf(p->instance, sizeof p->instance, "%s", name ? name : "VendorPlant");
    if (type != fmi2CoSimulation) { logmsg(p, fmi2Error, "only co-simulation"); free(p); return NULL; }
    if (!strncmp(loc, "file://", 7)) loc += 7;
    if (!strncmp(loc, "localhost/", 10)) loc += 9;
    snprintf(path, sizeof path, "%s%splant_data.txt", loc, loc[strlen(loc) - 1] == '/' ? "" : "/");
    if (!read_data(p, path, err, sizeof err)) { logmsg(p, fmi2Error, err); free(p); return NULL; }
    p->substeps = 40;
    for (int n = 0; n < p->d.n_cyl; n++) p->s.u_ms[n] = p->d.u_start_ms;  /* XML start values */
    return p;
}

void fmi2FreeInstance(fmi2Component c) {
    Plant *p = c;
    if (!p) return;
    free(p->d.T_mot);
    free(p->d.T_comb);
    free(p);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_def, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_def, fmi2Real stop) {
    (void)tol_def; (void)tol; (void)stop_def; (void)stop;
    ((Plant *)c)->s.time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { equilibrium(c); return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Plant *p = c;
    equilibrium(p);            /* with the injection set during initialisation */
    p->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    Plant *p = c;
    memset(&p->s, 0, sizeof p->s);
    for (int n = 0; n < p->d.n_cyl; n++) p->s.u_ms[n] = p->d.u_start_ms;
    p->initialized = 0;
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Plant *p = c;
    const double *x = p->s.x;
    for (size_t i = 0; i < nvr; i++) {
        unsigned r = vr[i];
        if (r >= 1 && r <= (unsigned)p->d.n_cyl) value[i] = p->s.u_ms[r - 1];
        else if (r == VR_FW_ANGLE) value[i] = x[1] * DEG;
        else if (r == VR_FW_SPEED) value[i] = x[4] * RPM;
        else if (r == VR_GEN_ANGLE) value[i] = x[2] * DEG;
        else if (r == VR_GEN_SPEED) value[i] = x[5] * RPM;
        else if (r > VR_WI && r <= VR_WI + (unsigned)p->d.n_cyl)
            value[i] = (p->d.W_mot + fuel_kg(&p->d, &p->s, r - VR_WI - 1) * p->d.W_comb) * 1e-3;
        else { logmsg(p, fmi2Error, "fmi2GetReal: unknown value reference"); return fmi2Error; }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Plant *p = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] < 1 || vr[i] > (unsigned)p->d.n_cyl) {
            logmsg(p, fmi2Error, "fmi2SetReal: only Cyl<n>_InjDur can be set");
            return fmi2Error;
        }
        if (!isfinite(value[i])) { logmsg(p, fmi2Error, "fmi2SetReal: injection is not finite"); return fmi2Error; }
        p->s.u_ms[vr[i] - 1] = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    Plant *p = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_SUBSTEPS) return fmi2Error;
        value[i] = p->substeps;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    Plant *p = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_SUBSTEPS || value[i] < 1 || p->initialized) {
            logmsg(p, fmi2Error, "fmi2SetInteger: Substeps must be >= 1 and set before initialisation");
            return fmi2Error;
        }
        p->substeps = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    PlantState *copy = *state ? *state : malloc(sizeof(PlantState));
    if (!copy) return fmi2Error;
    *copy = ((Plant *)c)->s;
    *state = copy;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!state) return fmi2Error;
    ((Plant *)c)->s = *(PlantState *)state;
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c; free(*state); *state = NULL; return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)c; (void)s; *size = sizeof(PlantState); return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size) {
    (void)c; if (size < sizeof(PlantState)) return fmi2Error; memcpy(b, s, sizeof(PlantState)); return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s) {
    if (size != sizeof(PlantState)) return fmi2Error;
    return fmi2GetFMUstate(c, s) == fmi2OK ? (memcpy(*s, b, size), fmi2OK) : fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior) {
    Plant *p = c;
    char msg[200];
    (void)no_set_prior;
    if (!(h > 0.0) || fabs(t - p->s.time) > 1e-9 * (1.0 + fabs(t))) {
        snprintf(msg, sizeof msg, "fmi2DoStep: t = %.12g, h = %.12g; expected t = %.12g and h > 0",
                 t, h, p->s.time);
        logmsg(p, fmi2Error, msg);
        return fmi2Error;
    }
    advance(p, h);
    p->s.time = t + h;
    for (int i = 0; i < 6; i++) if (!isfinite(p->s.x[i])) {
        logmsg(p, fmi2Error, "fmi2DoStep: the state is not finite");
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Plant *)c)->s.time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)c; (void)k; (void)v; return fmi2Discard;
}
