/* A plain C co-simulation host: dlopen the FMUs of a plan, run them Gauss-Seidel, exit.
 *
 *     c_host PLAN
 *
 * PLAN (written by tests/c_host/host.py) is a text file of lines:
 *     step H            communication step [s]
 *     stop T            stop time [s]
 *     fmu DIR MODEL_IDENTIFIER GUID NAME      an extracted FMU (instances in step order)
 *     param K TYPE VR VALUE                    TYPE R, I, B or S (S: the rest of the line)
 *     link FROM TO TYPE N vr_from... vr_to... [factor... offset...]   TYPE R (with the
 *                                              linear transformation) or I
 *     out K VR                                 a Real printed at the end
 * Sequence (FMI 2.0 co-simulation): instantiate, setupExperiment, parameters,
 * enterInitializationMode, inputs from the links in step order, exitInitializationMode;
 * per step and FMU in order: its inputs from the links, doStep(t, h). Then terminate and
 * freeInstance; the libraries stay loaded until the process exits.
 * Prints "out K VR VALUE" (%.17g) per out line and "us_per_step X" (the stepping loop's
 * wall time per communication step); log messages go to stderr as
 * "log NAME STATUS CATEGORY: TEXT" (the format applied as printf).
 * Exit status: 0 on success, 1 if a call fails (the function and status are printed).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define MAX_FMUS 8
#define MAX_LINKS 64
#define MAX_PARAMS 256
#define MAX_OUTS 64
#define MAX_N 256

typedef struct {
    char name[64];
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetIntegerTYPE *get_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetStringTYPE *set_string;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
} Fmu;

typedef struct {
    int from, to, n;
    char type;
    fmi2ValueReference vr_from[MAX_N], vr_to[MAX_N];
    double factor[MAX_N], offset[MAX_N];
} Link;

typedef struct {
    int k;
    char type;
    fmi2ValueReference vr;
    char value[512];
} Param;

static Fmu fmus[MAX_FMUS];
static Link links[MAX_LINKS];
static Param params[MAX_PARAMS];
static int n_fmus, n_links, n_params, n_outs, out_k[MAX_OUTS];
static fmi2ValueReference out_vr[MAX_OUTS];

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list args;
    va_start(args, message);
    fprintf(stderr, "log %s %d %s: ", name, (int)status, category ? category : "(null)");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static int check(fmi2Status status, const char *what, const Fmu *f)
{
    if (status <= fmi2Warning) return 0;
    printf("error %s %s status %d\n", f->name, what, (int)status);
    return 1;
}

static void *symbol(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        printf("error missing %s: %s\n", name, dlerror());
        exit(1);
    }
    return p;
}

static int load(Fmu *f, const char *dir, const char *mi, const char *guid)
{
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, mi);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        printf("error dlopen %s\n", dlerror());
        return 1;
    }
    f->instantiate = symbol(lib, "fmi2Instantiate");
    f->setup = symbol(lib, "fmi2SetupExperiment");
    f->enter = symbol(lib, "fmi2EnterInitializationMode");
    f->exit_init = symbol(lib, "fmi2ExitInitializationMode");
    f->set_real = symbol(lib, "fmi2SetReal");
    f->get_real = symbol(lib, "fmi2GetReal");
    f->set_integer = symbol(lib, "fmi2SetInteger");
    f->get_integer = symbol(lib, "fmi2GetInteger");
    f->set_boolean = symbol(lib, "fmi2SetBoolean");
    f->set_string = symbol(lib, "fmi2SetString");
    f->do_step = symbol(lib, "fmi2DoStep");
    f->terminate = symbol(lib, "fmi2Terminate");
    f->free_instance = symbol(lib, "fmi2FreeInstance");
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->c = f->instantiate(f->name, fmi2CoSimulation, guid, uri, &callbacks, fmi2False, fmi2True);
    if (f->c == NULL) {
        printf("error fmi2Instantiate %s returned NULL\n", f->name);
        return 1;
    }
    return 0;
}

static int set_param(const Param *p)
{
    Fmu *f = &fmus[p->k];
    if (p->type == 'R') {
        fmi2Real v = strtod(p->value, NULL);
        return check(f->set_real(f->c, &p->vr, 1, &v), "fmi2SetReal", f);
    }
    if (p->type == 'I') {
        fmi2Integer v = (fmi2Integer)strtol(p->value, NULL, 10);
        return check(f->set_integer(f->c, &p->vr, 1, &v), "fmi2SetInteger", f);
    }
    if (p->type == 'B') {
        fmi2Boolean v = strcmp(p->value, "1") == 0;
        return check(f->set_boolean(f->c, &p->vr, 1, &v), "fmi2SetBoolean", f);
    }
    fmi2String v = p->value;
    return check(f->set_string(f->c, &p->vr, 1, &v), "fmi2SetString", f);
}

/* The inputs of FMU k from its links. */
static int feed(int k)
{
    fmi2Real reals[MAX_N];
    fmi2Integer ints[MAX_N];
    for (int i = 0; i < n_links; i++) {
        const Link *l = &links[i];
        if (l->to != k) continue;
        Fmu *src = &fmus[l->from], *dst = &fmus[l->to];
        if (l->type == 'R') {
            if (check(src->get_real(src->c, l->vr_from, l->n, reals), "fmi2GetReal", src)) return 1;
            for (int j = 0; j < l->n; j++) reals[j] = l->factor[j] * reals[j] + l->offset[j];
            if (check(dst->set_real(dst->c, l->vr_to, l->n, reals), "fmi2SetReal", dst)) return 1;
        } else {
            if (check(src->get_integer(src->c, l->vr_from, l->n, ints), "fmi2GetInteger", src))
                return 1;
            if (check(dst->set_integer(dst->c, l->vr_to, l->n, ints), "fmi2SetInteger", dst))
                return 1;
        }
    }
    return 0;
}

static int read_plan(const char *file, double *h, double *stop, char dirs[][4096],
                     char mis[][128], char guids[][128])
{
    FILE *in = fopen(file, "r");
    if (in == NULL) return 1;
    char word[16];
    while (fscanf(in, "%15s", word) == 1) {
        if (strcmp(word, "step") == 0) {
            if (fscanf(in, "%lf", h) != 1) return 1;
        } else if (strcmp(word, "stop") == 0) {
            if (fscanf(in, "%lf", stop) != 1) return 1;
        } else if (strcmp(word, "fmu") == 0 && n_fmus < MAX_FMUS) {
            Fmu *f = &fmus[n_fmus];
            if (fscanf(in, "%4095s %127s %127s %63s", dirs[n_fmus], mis[n_fmus], guids[n_fmus],
                       f->name) != 4)
                return 1;
            n_fmus++;
        } else if (strcmp(word, "param") == 0 && n_params < MAX_PARAMS) {
            Param *p = &params[n_params++];
            if (fscanf(in, "%d %c %u ", &p->k, &p->type, &p->vr) != 3) return 1;
            if (fgets(p->value, sizeof p->value, in) == NULL) return 1;
            p->value[strcspn(p->value, "\n")] = '\0';
        } else if (strcmp(word, "link") == 0 && n_links < MAX_LINKS) {
            Link *l = &links[n_links++];
            if (fscanf(in, "%d %d %c %d", &l->from, &l->to, &l->type, &l->n) != 4) return 1;
            if (l->n < 1 || l->n > MAX_N) return 1;
            for (int j = 0; j < l->n; j++)
                if (fscanf(in, "%u", &l->vr_from[j]) != 1) return 1;
            for (int j = 0; j < l->n; j++)
                if (fscanf(in, "%u", &l->vr_to[j]) != 1) return 1;
            if (l->type == 'R') {
                for (int j = 0; j < l->n; j++)
                    if (fscanf(in, "%lf", &l->factor[j]) != 1) return 1;
                for (int j = 0; j < l->n; j++)
                    if (fscanf(in, "%lf", &l->offset[j]) != 1) return 1;
            }
        } else if (strcmp(word, "out") == 0 && n_outs < MAX_OUTS) {
            if (fscanf(in, "%d %u", &out_k[n_outs], &out_vr[n_outs]) != 2) return 1;
            n_outs++;
        } else {
            return 1;
        }
    }
    fclose(in);
    return 0;
}

int main(int argc, char **argv)
{
    static char dirs[MAX_FMUS][4096], mis[MAX_FMUS][128], guids[MAX_FMUS][128];
    double h = 0.0, stop = 0.0;
    if (argc != 2 || read_plan(argv[1], &h, &stop, dirs, mis, guids) || h <= 0.0) {
        printf("usage: c_host PLAN (a readable, well-formed plan)\n");
        return 2;
    }
    for (int k = 0; k < n_fmus; k++)
        if (load(&fmus[k], dirs[k], mis[k], guids[k])) return 1;
    for (int k = 0; k < n_fmus; k++)
        if (check(fmus[k].setup(fmus[k].c, fmi2False, 0.0, 0.0, fmi2True, stop),
                  "fmi2SetupExperiment", &fmus[k]))
            return 1;
    for (int i = 0; i < n_params; i++)
        if (set_param(&params[i])) return 1;
    for (int k = 0; k < n_fmus; k++)
        if (check(fmus[k].enter(fmus[k].c), "fmi2EnterInitializationMode", &fmus[k])) return 1;
    for (int k = 0; k < n_fmus; k++)
        if (feed(k)) return 1;
    for (int k = 0; k < n_fmus; k++)
        if (check(fmus[k].exit_init(fmus[k].c), "fmi2ExitInitializationMode", &fmus[k]))
            return 1;
    long steps = (long)(stop / h + 0.5);
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long s = 0; s < steps; s++) {
        double t = s * h;
        for (int k = 0; k < n_fmus; k++) {
            if (feed(k)) return 1;
            if (check(fmus[k].do_step(fmus[k].c, t, h, fmi2True), "fmi2DoStep", &fmus[k]))
                return 1;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    for (int i = 0; i < n_outs; i++) {
        Fmu *f = &fmus[out_k[i]];
        fmi2Real v;
        if (check(f->get_real(f->c, &out_vr[i], 1, &v), "fmi2GetReal", f)) return 1;
        printf("out %d %u %.17g\n", out_k[i], out_vr[i], v);
    }
    double wall = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
    printf("us_per_step %.3f\n", steps ? 1e6 * wall / steps : 0.0);
    for (int k = 0; k < n_fmus; k++) {
        if (check(fmus[k].terminate(fmus[k].c), "fmi2Terminate", &fmus[k])) return 1;
        fmus[k].free_instance(fmus[k].c);
    }
    fflush(stdout);
    return 0;
}
