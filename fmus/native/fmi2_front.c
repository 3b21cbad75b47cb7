/* The FMI 2.0 front of the cmgsim FMUs (linux64).
 *
 * binaries/linux64/<model>.so is this library.  It loads pythonfmu 0.7's own binary, which the build
 * puts beside it as libpythonfmu-export.so (orchestrator/build.py), and forwards the calls to it,
 * adding what pythonfmu's C++ wrapper does not let a Python slave do:
 *
 *  - The FMI 2.0 co-simulation state machine (fmi2_lifecycle.h, generated from fmus/lifecycle.py): a
 *    call its state does not allow returns fmi2Error with a message naming the call and the state,
 *    reaches no Python and changes nothing.  fmi2Instantiate enters "instantiated"; a call that
 *    fails (the slave logged an error) enters "error", a step that fails "step failed" (fmi2Discard),
 *    a Python exception (pythonfmu's fmi2Fatal) "fatal", where the instance is not touched again.
 *  - Refusals and failures.  pythonfmu ignores what the slave's Python methods return; only
 *    do_step's False comes out (fmi2Discard).  The slaves (fmus/base.py) log a value they refuse at
 *    error level in the category REFUSED_CATEGORY (the call changed nothing: fmi2Error, the state
 *    stays) and a failure of the model at error level in another category (fmi2Error and the error
 *    state; fmi2Discard and "step failed" during fmi2DoStep).
 *  - Messages at fmi2Error or fmi2Fatal reach the host's logger whatever loggingOn and the categories
 *    of fmi2SetDebugLogging say; the others are filtered as pythonfmu filtered them.  pythonfmu passes
 *    each message as the format argument with no variadic arguments, and so does the front, so a host
 *    that does not format (fmpy) shows it as it is.
 *  - Serialized states: fmi2DeSerializeFMUstate reads the header line the slaves write (fmus/lifecycle.py:
 *    magic, format version, model, GUID, state, length) and refuses bytes that are not a state of this
 *    FMU, of this format, whole, before any reaches Python.
 *  - No abort at process exit.  pythonfmu 0.7 keeps its interpreter state in a static std::shared_ptr:
 *    the exit handlers destroy it, then the library's destructor assigns nullptr to the destroyed
 *    pointer and releases its control block a second time (valgrind: an invalid read in
 *    finalizePythonInterpreter; then "corrupted double-linked list" or "free(): corrupted unsorted
 *    chunks", SIGABRT, in plain C and fmpy hosts).  The library never unloads (its STB_GNU_UNIQUE
 *    symbols keep glibc from unloading it), so the front loads it once per process, keeps itself
 *    loaded as well (RTLD_NODELETE), and registers an exit handler after pythonfmu's static
 *    constructor has registered its destructor: exit handlers run last registered first, so the
 *    front's calls finalizePythonInterpreter while the pointer is intact, and the two releases that
 *    follow find it empty.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi2_lifecycle.h"

#define INNER_NAME "libpythonfmu-export.so"

/* every function of pythonfmu's binary the front calls: X(name) */
#define INNER_FUNCTIONS(X) \
    X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode) \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) \
    X(SetReal) X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) \
    X(SerializedFMUstateSize) X(SerializeFMUstate) X(DeSerializeFMUstate) X(DoStep) X(GetStatus) \
    X(GetRealStatus) X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

/* pythonfmu's binary, loaded once per process (load_inner) */
static struct {
#define X(name) fmi2##name##TYPE *name;
    INNER_FUNCTIONS(X)
#undef X
    void (*finalize)(void);
    char error[3200];                   /* "" or why it could not be loaded */
} inner;

typedef struct {
    fmi2Component component;            /* pythonfmu's instance */
    unsigned state;                     /* one of STATE_* */
    char *name;
    char *guid;
    fmi2Real last_successful_time;      /* fmi2LastSuccessfulTime: the end of the last step that succeeded */
    fmi2CallbackFunctions host;         /* the host's callbacks, copied */
    fmi2CallbackFunctions mine;         /* what pythonfmu gets: log_message below, this record */
    int logging_on;
    size_t n_categories;
    char **categories;
    int refused, failed;                /* since the call began, the slave logged a refusal, a failure */
    char *failure;                      /* the first failure's message, for refusals in the error state */
} Front;

/* an FMU state as the front hands it out: pythonfmu's, and the state machine's state it belongs to */
#define STATE_TAG 0x636d6773u
typedef struct {
    unsigned tag;
    unsigned state;
    fmi2FMUstate inner;
} FrontState;

static void release_interpreter_at_exit(void)
{
    if (inner.finalize)
        inner.finalize();
}

static void load_inner(void)
{
    Dl_info self;
    if (!dladdr((void *)&load_inner, &self) || !self.dli_fname) {
        snprintf(inner.error, sizeof inner.error, "cannot find the folder of the FMU's binary");
        return;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    int folder = slash ? (int)(slash - self.dli_fname) + 1 : 0;
    char path[4096];
    snprintf(path, sizeof path, "%.*s%s", folder, self.dli_fname, INNER_NAME);
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        snprintf(inner.error, sizeof inner.error, "cannot load pythonfmu's binary: %.3000s", dlerror());
        return;
    }
#define X(name) \
    if (!(inner.name = (fmi2##name##TYPE *)dlsym(library, "fmi2" #name))) { \
        snprintf(inner.error, sizeof inner.error, "%.3000s has no fmi2" #name, path); \
        return; \
    }
    INNER_FUNCTIONS(X)
#undef X
    inner.finalize = (void (*)(void))dlsym(library, "finalizePythonInterpreter");
    dlopen(self.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);     /* keep the exit handler's code */
    atexit(release_interpreter_at_exit);
}

static void forget_categories(Front *f)
{
    for (size_t i = 0; i < f->n_categories; i++)
        free(f->categories[i]);
    free(f->categories);
    f->categories = NULL;
    f->n_categories = 0;
}

static void forget_front(Front *f)
{
    forget_categories(f);
    free(f->name);
    free(f->guid);
    free(f->failure);
    free(f);
}

static int category_on(const Front *f, fmi2String category)
{
    if (f->n_categories == 0)
        return 1;
    for (size_t i = 0; i < f->n_categories; i++)
        if (strcmp(f->categories[i], category ? category : "") == 0)
            return 1;
    return 0;
}

static void log_message(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Front *f = (Front *)env;
    if (status >= fmi2Error) {
        if (category && strcmp(category, REFUSED_CATEGORY) == 0) {
            f->refused = 1;
        } else {
            f->failed = 1;
            if (!f->failure && message)
                f->failure = strdup(message);
        }
    }
    if (f->host.logger && (status >= fmi2Error || (f->logging_on && category_on(f, category))))
        f->host.logger(f->host.componentEnvironment, instance, status, category, message);
}

/* The front's own refusal: logged at fmi2Error in REFUSED_CATEGORY; fmi2Error, nothing changed. */
static fmi2Status refuse(Front *f, const char *message)
{
    if (f->host.logger)
        f->host.logger(f->host.componentEnvironment, f->name, fmi2Error, REFUSED_CATEGORY, message);
    return fmi2Error;
}

/* the words of fmus/lifecycle.py's refusal() */
static fmi2Status illegal_call(Front *f, const char *call, unsigned allowed)
{
    char message[2048], states[256] = "";
    const char *state = "?";
    for (int i = 0; i < N_STATES; i++) {
        if (f->state == 1u << i)
            state = STATE_NAMES[i];
        if (allowed & 1u << i)
            snprintf(states + strlen(states), sizeof states - strlen(states), "%s%s", states[0] ? ", " : "",
                     STATE_NAMES[i]);
    }
    int n = snprintf(message, sizeof message, "%s is not allowed in state %s (allowed in: %s); the call is refused "
                     "and changes nothing", call, state, states[0] ? states : "no state of these FMUs");
    if (f->state == STATE_ERROR && f->failure && n > 0 && (size_t)n < sizeof message)
        snprintf(message + n, sizeof message - (size_t)n, " (the instance failed before: %.1500s)", f->failure);
    return refuse(f, message);
}

/* After pythonfmu's call: the status the host gets and the state the instance enters (success: the
 * state a successful call leads to, 0 for the same). */
static fmi2Status finish(Front *f, fmi2Status status, unsigned success)
{
    if (status >= fmi2Fatal) {
        f->state = STATE_FATAL;
        return fmi2Fatal;
    }
    if (f->refused && !f->failed)
        return fmi2Error;
    if (status == fmi2Discard)                   /* fmi2DoStep's failed step: it enters step failed itself */
        return fmi2Discard;
    if (f->failed || status == fmi2Error) {
        f->state = STATE_ERROR;
        return fmi2Error;
    }
    if (success)
        f->state = success;
    return status;
}

/* the first lines of every function of an instance: the front, the state machine's check */
#define BEGIN(c, call) \
    Front *f = (Front *)(c); \
    if (!f) \
        return fmi2Error; \
    if (!(f->state & ALLOWED_fmi2##call)) \
        return illegal_call(f, "fmi2" #call, ALLOWED_fmi2##call); \
    f->refused = f->failed = 0;

#define NOT_NULL(p) \
    if (!(p)) \
        return refuse(f, "fmi2: the argument " #p " is NULL; the call is refused and changes nothing");

/* a call of pythonfmu's function `name` for instance c, entering state `success` if it succeeds */
#define FORWARD(c, name, success, ...) \
    { \
        BEGIN(c, name) \
        return finish(f, inner.name(f->component, __VA_ARGS__), success); \
    }
#define FORWARD0(c, name, success) \
    { \
        BEGIN(c, name) \
        return finish(f, inner.name(f->component), success); \
    }
/* the same for a get or a set of nvr values: no NULL array with values to pass */
#define FORWARD_VALUES(c, name, vr, nvr, value) \
    { \
        BEGIN(c, name) \
        if (nvr > 0) { \
            NOT_NULL(vr) \
            NOT_NULL(value) \
        } \
        return finish(f, inner.name(f->component, vr, nvr, value), 0); \
    }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    static pthread_once_t once = PTHREAD_ONCE_INIT;
    if (!functions)
        return NULL;
    pthread_once(&once, load_inner);
    const char *why = inner.error[0] ? inner.error
                      : fmuType != fmi2CoSimulation ? "this FMU is for co-simulation only (fmuType fmi2CoSimulation)"
                      : !instanceName || !fmuGUID ? "fmi2Instantiate: instanceName and fmuGUID must not be NULL"
                      : NULL;
    if (why) {     /* without pythonfmu's binary no instance of this FMU can be made: fmi2Fatal */
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, inner.error[0] ? fmi2Fatal : fmi2Error,
                              inner.error[0] ? "logStatusFatal" : "logStatusError", why);
        return NULL;
    }
    Front *f = calloc(1, sizeof *f);
    if (!f || !(f->name = strdup(instanceName)) || !(f->guid = strdup(fmuGUID))) {
        if (f)
            forget_front(f);
        return NULL;
    }
    f->host = *functions;
    f->mine = *functions;
    f->mine.logger = log_message;
    f->mine.componentEnvironment = f;
    f->logging_on = loggingOn;
    /* pythonfmu always logs to the front, which decides what the host sees */
    f->component = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &f->mine, visible, fmi2True);
    if (!f->component) {
        forget_front(f);
        return NULL;
    }
    f->state = STATE_INSTANTIATED;
    return f;
}

void fmi2FreeInstance(fmi2Component c)
{
    Front *f = (Front *)c;
    if (!f)
        return;
    /* in the fatal state pythonfmu has released the slave already: freeing it again would corrupt the heap */
    if (f->state != STATE_FATAL)
        inner.FreeInstance(f->component);
    forget_front(f);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    BEGIN(c, SetDebugLogging)
    if (nCategories > 0)
        NOT_NULL(categories)
    forget_categories(f);
    f->logging_on = loggingOn;
    if (nCategories > 0) {
        f->categories = calloc(nCategories, sizeof *f->categories);
        if (!f->categories)
            return fmi2Error;
        for (size_t i = 0; i < nCategories; i++) {
            f->categories[i] = strdup(categories[i] ? categories[i] : "");
            f->n_categories = i + 1;
            if (!f->categories[i])
                return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN(c, SetupExperiment)
    fmi2Status status = finish(f, inner.SetupExperiment(f->component, toleranceDefined, tolerance, startTime,
                                                        stopTimeDefined, stopTime), 0);
    if (status == fmi2OK)
        f->last_successful_time = startTime;
    return status;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) FORWARD0(c, EnterInitializationMode, STATE_INITIALIZATION_MODE)

fmi2Status fmi2ExitInitializationMode(fmi2Component c) FORWARD0(c, ExitInitializationMode, STATE_STEP_COMPLETE)

fmi2Status fmi2Terminate(fmi2Component c) FORWARD0(c, Terminate, STATE_TERMINATED)

fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN(c, Reset)
    fmi2Status status = finish(f, inner.Reset(f->component), STATE_INSTANTIATED);
    if (status == fmi2OK) {
        free(f->failure);
        f->failure = NULL;
        f->last_successful_time = 0.0;
    }
    return status;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
    FORWARD_VALUES(c, GetReal, vr, nvr, value)

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
    FORWARD_VALUES(c, GetInteger, vr, nvr, value)

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
    FORWARD_VALUES(c, GetBoolean, vr, nvr, value)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
    FORWARD_VALUES(c, GetString, vr, nvr, value)

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
    FORWARD_VALUES(c, SetReal, vr, nvr, value)

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
    FORWARD_VALUES(c, SetInteger, vr, nvr, value)

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
    FORWARD_VALUES(c, SetBoolean, vr, nvr, value)

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
    FORWARD_VALUES(c, SetString, vr, nvr, value)

/* ------------------------------------------------------------------ FMU states */

static FrontState *front_state(Front *f, fmi2FMUstate state)
{
    FrontState *s = (FrontState *)state;
    if (!s || s->tag != STATE_TAG) {
        refuse(f, "fmi2: the FMU state given is not one this FMU made (or was freed); the call is refused and "
                  "changes nothing");
        return NULL;
    }
    return s;
}

/* *state becomes a front state holding pythonfmu's state `taken`, made by a call that returned status,
 * taken in the state machine's state taken_in; a state given in *state (checked before the call) is
 * overwritten, as FMI 2.0 says */
static fmi2Status hand_out(Front *f, fmi2FMUstate *state, fmi2Status status, fmi2FMUstate taken, unsigned taken_in)
{
    if (status > fmi2Warning)
        return status;
    FrontState *s = *state ? (FrontState *)*state : calloc(1, sizeof *s);
    if (!s) {
        inner.FreeFMUstate(f->component, &taken);
        return fmi2Error;
    }
    if (s->inner)
        inner.FreeFMUstate(f->component, &s->inner);
    s->tag = STATE_TAG;
    s->state = taken_in;
    s->inner = taken;
    *state = s;
    return status;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    BEGIN(c, GetFMUstate)
    NOT_NULL(state)
    if (*state && !front_state(f, *state))
        return fmi2Error;
    fmi2FMUstate taken = NULL;
    unsigned now = f->state;
    fmi2Status status = finish(f, inner.GetFMUstate(f->component, &taken), 0);
    return hand_out(f, state, status, taken, now);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    BEGIN(c, SetFMUstate)
    FrontState *s = front_state(f, state);
    if (!s)
        return fmi2Error;
    fmi2Status status = finish(f, inner.SetFMUstate(f->component, s->inner), s->state);
    if (status == fmi2OK && s->state != STATE_ERROR) {
        free(f->failure);
        f->failure = NULL;
    }
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    BEGIN(c, FreeFMUstate)
    if (!state || !*state)
        return fmi2OK;
    FrontState *s = front_state(f, *state);
    if (!s)
        return fmi2Error;
    fmi2Status status = finish(f, inner.FreeFMUstate(f->component, &s->inner), 0);
    s->tag = 0;
    free(s);
    *state = NULL;
    return status;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    BEGIN(c, SerializedFMUstateSize)
    NOT_NULL(size)
    FrontState *s = front_state(f, state);
    return s ? finish(f, inner.SerializedFMUstateSize(f->component, s->inner, size), 0) : fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[], size_t size)
{
    BEGIN(c, SerializeFMUstate)
    NOT_NULL(serializedState)
    FrontState *s = front_state(f, state);
    if (!s)
        return fmi2Error;
    size_t needed = 0;
    fmi2Status status = finish(f, inner.SerializedFMUstateSize(f->component, s->inner, &needed), 0);
    if (status > fmi2Warning)
        return status;
    if (size != needed) {
        char message[256];
        snprintf(message, sizeof message, "fmi2SerializeFMUstate: the buffer holds %zu bytes, the state needs %zu "
                 "(fmi2SerializedFMUstateSize); the call is refused and changes nothing", size, needed);
        return refuse(f, message);
    }
    return finish(f, inner.SerializeFMUstate(f->component, s->inner, serializedState, size), 0);
}

/* "" if bytes are a whole serialized state of this FMU (fmus/lifecycle.py), else why not; *state gets
 * the state machine's state it was taken in */
static void check_serialized(const Front *f, const fmi2Byte bytes[], size_t size, unsigned *state, char *why,
                             size_t n)
{
    why[0] = '\0';
    size_t magic = strlen(STATE_MAGIC);
    const char *end = memchr(bytes, '\n', size < STATE_HEADER_MAX ? size : STATE_HEADER_MAX);
    if (size < magic || memcmp(bytes, STATE_MAGIC, magic) != 0 || !end) {
        snprintf(why, n, "the %zu bytes are not a serialized state of a cmgsim FMU (they do not begin with a line "
                 "\"%s ...\")", size, STATE_MAGIC);
        return;
    }
    char line[STATE_HEADER_MAX + 1], word[64], model[STATE_HEADER_MAX], guid[STATE_HEADER_MAX];
    size_t header = (size_t)(end - bytes) + 1;
    memcpy(line, bytes, header - 1);
    line[header - 1] = '\0';
    int version;
    unsigned index;
    unsigned long long length;
    if (sscanf(line, "%63s %d %511s %511s %u %llu", word, &version, model, guid, &index, &length) != 6 ||
        index >= N_STATES || 1u << index == STATE_FATAL) {
        snprintf(why, n, "the header line of the serialized state is malformed: \"%.400s\"", line);
    } else if (version != STATE_FORMAT) {
        snprintf(why, n, "a serialized state of format version %d: this FMU reads version %d", version, STATE_FORMAT);
    } else if (strcmp(guid, f->guid) != 0) {
        snprintf(why, n, "a serialized state of %.200s with GUID %.100s, not of this FMU (GUID %.100s): another model "
                 "or another build of it", model, guid, f->guid);
    } else if (length != size - header) {
        snprintf(why, n, "the serialized state is truncated or altered: its header gives %llu bytes of state, %zu "
                 "follow it", length, size - header);
    } else {
        *state = 1u << index;
    }
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *state)
{
    BEGIN(c, DeSerializeFMUstate)
    NOT_NULL(serializedState)
    NOT_NULL(state)
    char why[1024], message[1200];
    unsigned taken_in = 0;
    check_serialized(f, serializedState, size, &taken_in, why, sizeof why);
    if (why[0]) {
        snprintf(message, sizeof message, "fmi2DeSerializeFMUstate: %s; the call is refused and changes nothing", why);
        return refuse(f, message);
    }
    if (*state && !front_state(f, *state))
        return fmi2Error;
    fmi2FMUstate taken = NULL;
    fmi2Status status = finish(f, inner.DeSerializeFMUstate(f->component, serializedState, size, &taken), 0);
    return hand_out(f, state, status, taken, taken_in);
}

/* ------------------------------------------------------------------ the rest */

/* a call of a capability the model description does not declare: refused, whatever the state */
#define UNSUPPORTED(c, call, capability) \
    { \
        BEGIN(c, call) \
        return refuse(f, "fmi2" #call ": this FMU does not provide it (" capability " in its model description); " \
                         "the call is refused and changes nothing"); \
    }

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
    UNSUPPORTED(c, GetDirectionalDerivative, "providesDirectionalDerivative is false")

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
    UNSUPPORTED(c, SetRealInputDerivatives, "canInterpolateInputs is false")

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
    UNSUPPORTED(c, GetRealOutputDerivatives, "maxOutputDerivativeOrder is 0")

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    BEGIN(c, DoStep)
    fmi2Status status = finish(f, inner.DoStep(f->component, currentCommunicationPoint, communicationStepSize,
                                               noSetFMUStatePriorToCurrentPoint), STATE_STEP_COMPLETE);
    if (status == fmi2Discard)                  /* the slave refused the step: it keeps its start (fmus/base.py) */
        f->state = STATE_STEP_FAILED;
    else if (status == fmi2OK)
        f->last_successful_time = currentCommunicationPoint + communicationStepSize;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c) UNSUPPORTED(c, CancelStep, "canRunAsynchronuously is false")

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
    FORWARD(c, GetStatus, 0, s, value)

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    BEGIN(c, GetRealStatus)
    NOT_NULL(value)
    if (s == fmi2LastSuccessfulTime) {          /* after fmi2Discard the outputs are those of this time */
        *value = f->last_successful_time;
        return fmi2OK;
    }
    return finish(f, inner.GetRealStatus(f->component, s, value), 0);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
    FORWARD(c, GetIntegerStatus, 0, s, value)

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    BEGIN(c, GetBooleanStatus)
    NOT_NULL(value)
    if (s == fmi2Terminated) {                  /* a failed step ends the simulation: the slave steps no more */
        *value = f->state == STATE_STEP_FAILED ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return finish(f, inner.GetBooleanStatus(f->component, s, value), 0);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
    FORWARD(c, GetStringStatus, 0, s, value)
