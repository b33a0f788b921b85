/* The FMI 2.0 binary of our FMUs: a loader in front of pythonfmu's export library.
 *
 * fmus/build.py compiles this file once per FMU (binaries/linux64/<ModelIdentifier>.so)
 * and ships pythonfmu 0.7.0's library beside it as <ModelIdentifier>_pythonfmu.so. Every
 * fmi2 function is forwarded to that library; what this layer adds, in any host (Python
 * or not):
 *
 * - Python without LD_PRELOAD: if the process has no Python, fmi2Instantiate loads
 *   libpython with RTLD_GLOBAL (POWERBALANCE_LIBPYTHON, else the build's library, else
 *   its soname on the loader path) and starts the interpreter with Py_InitializeFromConfig
 *   (UTF-8 mode under a C locale, no signal handlers, the environment of the build's
 *   python executable unless POWERBALANCE_PYTHON or PYTHONHOME says otherwise). A Python
 *   that cannot be loaded or started fails fmi2Instantiate with a logged message naming
 *   what to set, instead of an undefined symbol or an abort.
 * - The GUID and the FMU type are checked at fmi2Instantiate (NULL with a logged reason).
 * - Log messages carry a declared LogCategory (pythonfmu passes NULL for its own) and are
 *   passed printf-safe ('%' doubled; pythonfmu passes the text as the format).
 * - Status: pythonfmu reports every Python exception as fmi2Fatal. The adapter marks an
 *   exception that leaves the interpreter intact (powerbalance_error_is_recoverable, called
 *   through ctypes on the calling thread) and the call then returns fmi2Error. The
 *   serialisation calls, not offered (canSerializeFMUstate is false), return fmi2Error.
 * - A clean exit: pythonfmu 0.7.0 keeps its interpreter state in a static shared_ptr that
 *   its library destructor resets after the C++ static destructors freed it (a
 *   use-after-free that crashes hosts at exit). An atexit handler registered after that
 *   library is loaded runs before both (LIFO) and resets the pointer once; the later resets
 *   find it empty. A dlclose of this library runs the handler too (__cxa_atexit).
 *
 * Compile-time definitions (fmus/build.py): PB_GUID, PB_INNER (file name of pythonfmu's
 * library), PB_LIBPYTHON (path of the build's libpython), PB_LIBPYTHON_SONAME,
 * PB_PYTHON (the build's python executable), PB_PY_VERSION ("3.11.").
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

#define EXPORT __attribute__((visibility("default")))

/* ------------------------------------------------------------------ status and logging */

static __thread int recoverable; /* set by the adapter before its exception reaches C */

EXPORT void powerbalance_error_is_recoverable(void) { recoverable = 1; }

static fmi2Status settle(fmi2Status status)
{
    if (status == fmi2Fatal && recoverable) status = fmi2Error;
    recoverable = 0;
    return status;
}

/* The declared LogCategory (pythonfmu's list) of a message with this status. */
static const char *category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* `text` to the host's logger as a printf-safe format: every '%' doubled. */
static void emit(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, fmi2String name,
                 fmi2Status status, fmi2String category, const char *text)
{
    if (logger == NULL) return;
    size_t n = strlen(text), extra = 0;
    for (size_t i = 0; i < n; i++) extra += text[i] == '%';
    char *safe = malloc(n + extra + 1);
    if (safe == NULL) return;
    char *out = safe;
    for (size_t i = 0; i < n; i++) {
        *out++ = text[i];
        if (text[i] == '%') *out++ = '%';
    }
    *out = '\0';
    if (category == NULL || category[0] == '\0') category = category_of(status);
    logger(env, name ? name : "", status, category, safe);
    free(safe);
}

/* One instance: pythonfmu's component and the callbacks it was given (ours, holding the host's). */
typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions callbacks;
    fmi2CallbackLogger host_logger;
    fmi2ComponentEnvironment host_env;
} Instance;

/* pythonfmu's logger calls, with its message as the format and no arguments. */
static void forward_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    const Instance *s = env;
    static const char fatal_prefix[] = "Fatal py exception encountered: ";
    if (status == fmi2Fatal && recoverable) {
        status = fmi2Error;
        category = NULL;
        if (strncmp(message, fatal_prefix, sizeof fatal_prefix - 1) == 0)
            message += sizeof fatal_prefix - 1;
    }
    emit(s->host_logger, s->host_env, name, status, category, message);
}

/* ------------------------------------------------------------------ loading */

#define INNER_FUNCTIONS(X)                                                                     \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetDebugLogging) X(fmi2SetupExperiment)       \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) X(fmi2SetReal)        \
    X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate)                   \
    X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2GetDirectionalDerivative)                     \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep)               \
    X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)            \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

static struct {
#define FIELD(f) f##TYPE *f;
    INNER_FUNCTIONS(FIELD)
#undef FIELD
    void (*finalize)(void);
} inner;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int loaded;            /* 1: inner is complete */
static char load_error[1500]; /* why loading failed (kept: a failed start is not retried) */

static void at_exit(void)
{
    if (inner.finalize) inner.finalize();
}

/* Python's symbols in the process, loading libpython if there are none; 0 on success. */
static int find_python(void)
{
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) return 0;
    const char *env = getenv("POWERBALANCE_LIBPYTHON"); /* if set, the only candidate */
    int chosen = env != NULL && env[0] != '\0';
    const char *tried[] = {chosen ? env : PB_LIBPYTHON, chosen ? NULL : PB_LIBPYTHON_SONAME};
    char errors[1024] = "";
    for (size_t i = 0; i < sizeof tried / sizeof *tried; i++) {
        if (tried[i] == NULL || tried[i][0] == '\0') continue;
        if (dlopen(tried[i], RTLD_NOW | RTLD_GLOBAL) != NULL) return 0;
        size_t used = strlen(errors);
        snprintf(errors + used, sizeof errors - used, "%s%s", used ? "; " : "", dlerror());
    }
    snprintf(load_error, sizeof load_error,
             "no Python in this process and libpython could not be loaded (%s). Set "
             "POWERBALANCE_LIBPYTHON to the path of the shared library of a Python %sx "
             "(%s) whose environment has numpy and scipy",
             errors, PB_PY_VERSION, PB_LIBPYTHON_SONAME);
    return -1;
}

#define PYFUNC(name) __typeof__(&name) p_##name = (__typeof__(&name))dlsym(RTLD_DEFAULT, #name)

/* Start the interpreter if nobody has (a non-Python host); 0 on success. */
static int start_python(void)
{
    PYFUNC(Py_IsInitialized);
    PYFUNC(Py_GetVersion);
    PYFUNC(PyConfig_InitPythonConfig);
    PYFUNC(PyConfig_SetBytesString);
    PYFUNC(PyConfig_Clear);
    PYFUNC(Py_InitializeFromConfig);
    PYFUNC(PyStatus_Exception);
    PYFUNC(PyEval_SaveThread);
    if (!(p_Py_IsInitialized && p_Py_GetVersion && p_PyConfig_InitPythonConfig &&
          p_PyConfig_SetBytesString && p_PyConfig_Clear && p_Py_InitializeFromConfig &&
          p_PyStatus_Exception && p_PyEval_SaveThread)) {
        snprintf(load_error, sizeof load_error, "the loaded libpython lacks the PyConfig API");
        return -1;
    }
    if (p_Py_IsInitialized()) return 0; /* a Python host: its interpreter runs the FMU */
    const char *version = p_Py_GetVersion();
    int version_length = (int)strcspn(version, " "); /* "3.11.7 (main, ...)": "3.11.7" */
    if (strncmp(version, PB_PY_VERSION, strlen(PB_PY_VERSION)) != 0) {
        snprintf(load_error, sizeof load_error,
                 "the loaded libpython is Python %.*s but this FMU was built for %sx; set "
                 "POWERBALANCE_LIBPYTHON to a Python %sx shared library",
                 version_length, version, PB_PY_VERSION, PB_PY_VERSION);
        return -1;
    }
    PyConfig config;
    p_PyConfig_InitPythonConfig(&config);
    config.install_signal_handlers = 0;
    config.parse_argv = 0;
    const char *python = getenv("POWERBALANCE_PYTHON");
    if ((python == NULL || python[0] == '\0') && getenv("PYTHONHOME") == NULL &&
        access(PB_PYTHON, X_OK) == 0)
        python = PB_PYTHON;
    PyStatus status = {0};
    if (python != NULL && python[0] != '\0')
        status = p_PyConfig_SetBytesString(&config, &config.program_name, python);
    if (!p_PyStatus_Exception(status)) status = p_Py_InitializeFromConfig(&config);
    p_PyConfig_Clear(&config);
    if (p_PyStatus_Exception(status)) {
        snprintf(load_error, sizeof load_error,
                 "Python %.*s could not start (%s%s%s). Set PYTHONHOME to the prefix of that "
                 "Python installation, or POWERBALANCE_PYTHON to the python executable of an "
                 "environment with numpy and scipy",
                 version_length, version, status.func ? status.func : "", status.func ? ": " : "",
                 status.err_msg ? status.err_msg : "unknown error");
        return -1;
    }
    p_PyEval_SaveThread(); /* release the GIL: pythonfmu takes it per call, from any thread */
    return 0;
}

/* pythonfmu's library from beside this one; 0 on success. */
static int open_inner(void)
{
    Dl_info self;
    if (!dladdr((void *)&open_inner, &self) || self.dli_fname == NULL) {
        snprintf(load_error, sizeof load_error, "cannot find the path of the FMU binary");
        return -1;
    }
    char path[4096];
    const char *slash = strrchr(self.dli_fname, '/');
    int dir = slash ? (int)(slash - self.dli_fname) : 1;
    snprintf(path, sizeof path, "%.*s/%s", dir, slash ? self.dli_fname : ".", PB_INNER);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        snprintf(load_error, sizeof load_error, "cannot load pythonfmu's library: %.1000s", dlerror());
        return -1;
    }
#define LOOKUP(f)                                                                              \
    if ((inner.f = (f##TYPE *)dlsym(lib, #f)) == NULL) {                                       \
        snprintf(load_error, sizeof load_error, "%s has no %s", PB_INNER, #f);                 \
        return -1;                                                                             \
    }
    INNER_FUNCTIONS(LOOKUP)
#undef LOOKUP
    inner.finalize = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    if (inner.finalize != NULL) atexit(at_exit);
    return 0;
}

static const char *load(void)
{
    pthread_mutex_lock(&load_lock);
    if (!loaded && load_error[0] == '\0' && find_python() == 0 && start_python() == 0 &&
        open_inner() == 0)
        loaded = 1;
    pthread_mutex_unlock(&load_lock);
    return loaded ? NULL : load_error;
}

/* ------------------------------------------------------------------ FMI 2.0 functions */

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    char why[2300];
    why[0] = '\0';
    const char *problem;
    if (fmuType != fmi2CoSimulation) {
        snprintf(why, sizeof why, "fmi2Instantiate: this FMU supports co-simulation only");
    } else if (fmuGUID == NULL || strcmp(fmuGUID, PB_GUID) != 0) {
        snprintf(why, sizeof why,
                 "fmi2Instantiate: GUID %.80s does not match this FMU's %s (modelDescription.xml "
                 "of the same .fmu)",
                 fmuGUID ? fmuGUID : "(null)", PB_GUID);
    } else if (functions == NULL || fmuResourceLocation == NULL) {
        snprintf(why, sizeof why, "fmi2Instantiate: no callback functions or resource location");
    } else if ((problem = load()) != NULL) {
        snprintf(why, sizeof why, "fmi2Instantiate: %s", problem);
    }
    if (why[0] != '\0') {
        emit(logger, env, instanceName, fmi2Error, NULL, why);
        return NULL;
    }
    Instance *s = calloc(1, sizeof *s);
    if (s == NULL) return NULL;
    s->callbacks = *functions;
    s->callbacks.logger = forward_log;
    s->callbacks.componentEnvironment = s;
    s->host_logger = logger;
    s->host_env = env;
    s->inner = inner.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation,
                                     &s->callbacks, visible, loggingOn);
    recoverable = 0;
    if (s->inner == NULL) {
        free(s);
        return NULL;
    }
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance *s = c;
    if (s == NULL) return;
    inner.fmi2FreeInstance(s->inner);
    recoverable = 0;
    free(s);
}

#define INNER(c) (((Instance *)(c))->inner)
#define CHECK(c)                                                                               \
    if ((c) == NULL) return fmi2Error

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                      const fmi2String categories[])
{
    CHECK(c);
    return settle(inner.fmi2SetDebugLogging(INNER(c), on, n, categories));
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CHECK(c);
    return settle(inner.fmi2SetupExperiment(INNER(c), toleranceDefined, tolerance, startTime,
                                            stopTimeDefined, stopTime));
}

#define FORWARD0(f)                                                                            \
    EXPORT fmi2Status f(fmi2Component c)                                                       \
    {                                                                                          \
        CHECK(c);                                                                              \
        return settle(inner.f(INNER(c)));                                                      \
    }
FORWARD0(fmi2EnterInitializationMode)
FORWARD0(fmi2ExitInitializationMode)
FORWARD0(fmi2Terminate)
FORWARD0(fmi2Reset)
FORWARD0(fmi2CancelStep)

#define FORWARD_VALUES(f, T)                                                                   \
    EXPORT fmi2Status f(fmi2Component c, const fmi2ValueReference vr[], size_t n, T value[])  \
    {                                                                                          \
        CHECK(c);                                                                              \
        return settle(inner.f(INNER(c), vr, n, value));                                        \
    }
FORWARD_VALUES(fmi2GetReal, fmi2Real)
FORWARD_VALUES(fmi2GetInteger, fmi2Integer)
FORWARD_VALUES(fmi2GetBoolean, fmi2Boolean)
FORWARD_VALUES(fmi2GetString, fmi2String)
FORWARD_VALUES(fmi2SetReal, const fmi2Real)
FORWARD_VALUES(fmi2SetInteger, const fmi2Integer)
FORWARD_VALUES(fmi2SetBoolean, const fmi2Boolean)
FORWARD_VALUES(fmi2SetString, const fmi2String)

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CHECK(c);
    return settle(inner.fmi2GetFMUstate(INNER(c), state));
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    CHECK(c);
    return settle(inner.fmi2SetFMUstate(INNER(c), state));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CHECK(c);
    return settle(inner.fmi2FreeFMUstate(INNER(c), state));
}

/* canSerializeFMUstate is false: a misuse the instance survives, hence fmi2Error. */
static fmi2Status no_serialization(fmi2Component c, const char *function)
{
    CHECK(c);
    Instance *s = c;
    char text[200];
    snprintf(text, sizeof text,
             "%s: this FMU does not serialize FMU states (canSerializeFMUstate=\"false\"); "
             "use fmi2GetFMUstate/fmi2SetFMUstate",
             function);
    emit(s->host_logger, s->host_env, "", fmi2Error, NULL, text);
    return fmi2Error;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    return no_serialization(c, "fmi2SerializedFMUstateSize");
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                        size_t size)
{
    return no_serialization(c, "fmi2SerializeFMUstate");
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                          fmi2FMUstate *state)
{
    return no_serialization(c, "fmi2DeSerializeFMUstate");
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                               const fmi2ValueReference unknown[], size_t nu,
                                               const fmi2ValueReference known[], size_t nk,
                                               const fmi2Real dv_known[], fmi2Real dv_unknown[])
{
    CHECK(c);
    return settle(
        inner.fmi2GetDirectionalDerivative(INNER(c), unknown, nu, known, nk, dv_known, dv_unknown));
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t n, const fmi2Integer order[],
                                              const fmi2Real value[])
{
    CHECK(c);
    return settle(inner.fmi2SetRealInputDerivatives(INNER(c), vr, n, order, value));
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t n, const fmi2Integer order[],
                                               fmi2Real value[])
{
    CHECK(c);
    return settle(inner.fmi2GetRealOutputDerivatives(INNER(c), vr, n, order, value));
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    CHECK(c);
    return settle(inner.fmi2DoStep(INNER(c), t, h, noSetPrior));
}

#define FORWARD_STATUS(f, T)                                                                   \
    EXPORT fmi2Status f(fmi2Component c, const fmi2StatusKind kind, T *value)                  \
    {                                                                                          \
        CHECK(c);                                                                              \
        return settle(inner.f(INNER(c), kind, value));                                         \
    }
FORWARD_STATUS(fmi2GetStatus, fmi2Status)
FORWARD_STATUS(fmi2GetRealStatus, fmi2Real)
FORWARD_STATUS(fmi2GetIntegerStatus, fmi2Integer)
FORWARD_STATUS(fmi2GetBooleanStatus, fmi2Boolean)
FORWARD_STATUS(fmi2GetStringStatus, fmi2String)
