/* A minimal non-Python FMI 2.0 co-simulation host: loads an extracted FMU's
 * linux64 binary, runs N fixed steps and prints one Real output per step.
 * Used by tests/test_interop.py to check what a C/C++ importer needs to run a
 * pythonfmu FMU (README "Using the FMUs elsewhere").
 *   host <unzipped-fmu-dir> <modelIdentifier> <guid> <vr> <steps> <h>
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%d] %s: ", status, name);
    vfprintf(stderr, message, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

#define LOAD(f) f##TYPE *f = (f##TYPE *)dlsym(lib, #f); if (!f) { fprintf(stderr, "no %s\n", #f); return 3; }

int main(int argc, char **argv) {
    if (argc != 7) { fprintf(stderr, "usage: host dir id guid vr steps h\n"); return 2; }
    char path[4096], uri[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); return 4; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep) LOAD(fmi2GetReal) LOAD(fmi2Terminate)
    LOAD(fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], uri, &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 5; }
    fmi2ValueReference vr = (fmi2ValueReference)atoi(argv[4]);
    int steps = atoi(argv[5]);
    double h = atof(argv[6]), value;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
        fmi2EnterInitializationMode(c) > fmi2Warning || fmi2ExitInitializationMode(c) > fmi2Warning)
        return 6;
    for (int k = 0; k < steps; k++) {
        if (fmi2DoStep(c, k * h, h, fmi2True) > fmi2Warning) return 7;
        fmi2GetReal(c, &vr, 1, &value);
        printf("%.17g\n", value);
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
