/* A plain C master of the tests' own (tests/fmus/test_fmi_sequences.py): no Python of its own, as
 * Ecos's program or a C++ tool loads an FMU.
 *
 *     c_master BINARY RESOURCES_URI GUID INSTANCES STEPS DLCLOSE
 *
 * dlopens the FMU's linux64 binary and runs INSTANCES instances in turn, each: fmi2Instantiate,
 * fmi2SetupExperiment, initialization, STEPS steps of 10 ms, fmi2Reset, the same again, fmi2Terminate,
 * fmi2FreeInstance; then dlcloses the binary if DLCLOSE is 1, and returns from main (exit).  Prints
 * "ok" and exits 0 when every call returned fmi2OK; a message at fmi2Error or worse goes to stderr. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    if (status >= fmi2Error)
        fprintf(stderr, "[%d] %s %s: %s\n", (int)status, instance ? instance : "", category ? category : "",
                message ? message : "");
}

#define LOAD(name) \
    fmi2##name##TYPE *name = (fmi2##name##TYPE *)dlsym(library, "fmi2" #name); \
    if (!name) { \
        fprintf(stderr, "no fmi2" #name "\n"); \
        return 3; \
    }

#define CHECK(call) \
    if ((call) != fmi2OK) { \
        fprintf(stderr, "%s failed\n", #call); \
        return 1; \
    }

int main(int argc, char **argv)
{
    if (argc != 7) {
        fprintf(stderr, "usage: c_master BINARY RESOURCES_URI GUID INSTANCES STEPS DLCLOSE\n");
        return 2;
    }
    void *library = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 3;
    }
    LOAD(Instantiate) LOAD(FreeInstance) LOAD(SetupExperiment) LOAD(EnterInitializationMode)
    LOAD(ExitInitializationMode) LOAD(Terminate) LOAD(Reset) LOAD(DoStep)
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    int instances = atoi(argv[4]), steps = atoi(argv[5]);
    for (int i = 0; i < instances; i++) {
        char name[32];
        snprintf(name, sizeof name, "c%d", i);
        fmi2Component c = Instantiate(name, fmi2CoSimulation, argv[3], argv[2], &callbacks, fmi2False, fmi2False);
        if (!c) {
            fprintf(stderr, "fmi2Instantiate failed\n");
            return 1;
        }
        for (int run = 0; run < 2; run++) {
            CHECK(SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
            CHECK(EnterInitializationMode(c))
            CHECK(ExitInitializationMode(c))
            for (int k = 0; k < steps; k++)
                CHECK(DoStep(c, 0.01 * k, 0.01, fmi2True))
            if (run == 0)
                CHECK(Reset(c))
        }
        CHECK(Terminate(c))
        FreeInstance(c);
    }
    if (atoi(argv[6]))
        dlclose(library);
    printf("ok\n");
    return 0;
}
