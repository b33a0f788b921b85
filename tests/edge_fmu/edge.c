/*
 * Edge: a small FMI 2.0 co-simulation FMU in C that exercises the edges of the standard
 * for the master's tests (tests/test_fmi_edges.py). Value references:
 *
 *   0 x       Real output, initial exact, start 1   state: x' = -k x (explicit Euler per step)
 *   1 k       Real parameter fixed, start 1, min 0, max 10
 *   2 t       Real output                           time at the end of the last step
 *   3 h_last  Real output                           size of the last communication step
 *   4 ur      Real input                            direct feedthrough: yr = 2 ur
 *   5 yr      Real output (depends on ur)
 *   6 ui      Integer input, start 0
 *   7 yi      Integer output = ui + 1
 *   8 mode    Enumeration (Mode: Off 1, On 2, Boost 3) parameter tunable, start 2
 *   9 mode_in Enumeration input, start 1
 *  10 mode_out Enumeration output = mode_in (or mode when mode_in is Off)
 *  11 label   String parameter tunable, start "edge"
 *  12 text    String output = label, or the String input when it is not empty
 *  13 s_in    String input, start ""
 *  14 stop_at Real parameter: doStep ending after it returns Discard and asks to terminate
 *  15 fail_at Real parameter: doStep ending after it returns Error
 *  16 fail_init Boolean parameter: fmi2ExitInitializationMode returns Error
 *  17 n       Integer output, steps done
 *
 * Every lifecycle call (instantiate ... free, not the per-step get/set/doStep) is logged
 * (category "logCalls") so that a test sees the call sequence; a call the FMI 2.0 state
 * machine forbids logs "Illegal call sequence" and returns Error.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

enum { INSTANTIATED, INIT_MODE, STEPPING, TERMINATED, ERROR_STATE };

typedef struct {
    double x, k, t, h_last, ur, stop_at, fail_at, last_ok;
    int ui, mode, mode_in, fail_init, n, terminated, state;
    char label[256], s_in[256], name[128];
    fmi2CallbackFunctions cb;
} Edge;

static void logf_(Edge *e, fmi2Status s, const char *cat, const char *text) {
    if (e->cb.logger) e->cb.logger(e->cb.componentEnvironment, e->name, s, cat, "%s", text);
}

static int allowed(Edge *e, const char *call, int ok) {
    if (strncmp(call, "fmi2Set", 7) && strcmp(call, "fmi2DoStep"))
        logf_(e, fmi2OK, "logCalls", call);
    if (!ok) {
        char msg[200];
        snprintf(msg, sizeof msg, "%s: Illegal call sequence (state %d)", call, e->state);
        logf_(e, fmi2Error, "logStatusError", msg);
        e->state = ERROR_STATE;
    }
    return ok;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    Edge *e = calloc(1, sizeof(Edge));
    if (!e) return NULL;
    e->cb = *cb;
    snprintf(e->name, sizeof e->name, "%s", name);
    e->x = 1.0; e->k = 1.0; e->mode = 2; e->mode_in = 1;
    e->stop_at = 1e300; e->fail_at = 1e300;
    snprintf(e->label, sizeof e->label, "edge");
    e->state = INSTANTIATED;
    allowed(e, "fmi2Instantiate", 1);
    return e;
}

void fmi2FreeInstance(fmi2Component c) {
    Edge *e = c;
    allowed(e, "fmi2FreeInstance", 1);
    free(e);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stop_on, fmi2Real stop) {
    Edge *e = c;
    if (!allowed(e, "fmi2SetupExperiment", e->state == INSTANTIATED)) return fmi2Error;
    e->t = e->last_ok = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Edge *e = c;
    if (!allowed(e, "fmi2EnterInitializationMode", e->state == INSTANTIATED)) return fmi2Error;
    e->state = INIT_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Edge *e = c;
    if (!allowed(e, "fmi2ExitInitializationMode", e->state == INIT_MODE)) return fmi2Error;
    if (e->fail_init) {
        logf_(e, fmi2Error, "logStatusError", "fail_init is set");
        e->state = ERROR_STATE;
        return fmi2Error;
    }
    e->state = STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Edge *e = c;
    if (!allowed(e, "fmi2Terminate", e->state == STEPPING)) return fmi2Error;
    e->state = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Edge *e = c;
    if (!allowed(e, "fmi2DoStep", e->state == STEPPING)) return fmi2Error;
    if (t + h > e->stop_at + 1e-12) {
        e->terminated = 1;
        e->last_ok = t;
        logf_(e, fmi2Discard, "logStatusDiscard", "stop_at reached: asking to terminate");
        return fmi2Discard;
    }
    if (t + h > e->fail_at + 1e-12) {
        logf_(e, fmi2Error, "logStatusError", "fail_at reached");
        e->state = ERROR_STATE;
        return fmi2Error;
    }
    e->x += h * (-e->k * e->x);
    e->t = t + h;
    e->h_last = h;
    e->last_ok = e->t;
    e->n += 1;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }

static int writable(Edge *e, const char *call) {
    return allowed(e, call, e->state == INSTANTIATED || e->state == INIT_MODE || e->state == STEPPING);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Edge *e = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 0: v[i] = e->x; break;
            case 1: v[i] = e->k; break;
            case 2: v[i] = e->t; break;
            case 3: v[i] = e->h_last; break;
            case 4: v[i] = e->ur; break;
            case 5: v[i] = 2.0 * e->ur; break;
            case 14: v[i] = e->stop_at; break;
            case 15: v[i] = e->fail_at; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Edge *e = c;
    if (!writable(e, "fmi2SetReal")) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 0: e->x = v[i]; break;
            case 1: e->k = v[i]; break;
            case 4: e->ur = v[i]; break;
            case 14: e->stop_at = v[i]; break;
            case 15: e->fail_at = v[i]; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Edge *e = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 6: v[i] = e->ui; break;
            case 7: v[i] = e->ui + 1; break;
            case 8: v[i] = e->mode; break;
            case 9: v[i] = e->mode_in; break;
            case 10: v[i] = e->mode_in == 1 ? e->mode : e->mode_in; break;
            case 17: v[i] = e->n; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Edge *e = c;
    if (!writable(e, "fmi2SetInteger")) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 6: e->ui = v[i]; break;
            case 8: e->mode = v[i]; break;
            case 9: e->mode_in = v[i]; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Edge *e = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 16) return fmi2Error;
        v[i] = e->fail_init;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    Edge *e = c;
    if (!writable(e, "fmi2SetBoolean")) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 16) return fmi2Error;
        e->fail_init = v[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    Edge *e = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 11: v[i] = e->label; break;
            case 12: v[i] = e->s_in[0] ? e->s_in : e->label; break;
            case 13: v[i] = e->s_in; break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    Edge *e = c;
    if (!writable(e, "fmi2SetString")) return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
            case 11: snprintf(e->label, sizeof e->label, "%s", v[i]); break;
            case 13: snprintf(e->s_in, sizeof e->s_in, "%s", v[i]); break;
            default: return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    Edge *e = c;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = e->last_ok;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    Edge *e = c;
    if (s != fmi2Terminated) return fmi2Discard;
    *v = e->terminated;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Discard; }

/* not supported */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) { return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
