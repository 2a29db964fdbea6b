/*
 * A minimal native FMI 2.0 co-simulation host, as C tools (Simulink, Dymola, fmusim) load an
 * FMU: no Python in the process, the binary opened with dlopen(RTLD_NOW | RTLD_LOCAL).
 *
 *   host SO GUID RESOURCES_URI STEPS H VR...
 *
 * Instantiates the FMU, sets up an experiment from 0, initializes, does STEPS steps of H,
 * prints "value <vr> <value>" for each VR, terminates, frees, prints "done" and returns 0 from
 * main (so the process exits through every library's destructors). Any failure returns 3..7.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
  va_list ap;
  (void)env;
  printf("log %s [%d] %s: ", name ? name : "?", (int)status, category ? category : "");
  va_start(ap, message);
  vprintf(message, ap);
  va_end(ap);
  printf("\n");
  fflush(stdout);
}

#define SYM(T, n)                                  \
  T *n = (T *)dlsym(h, #n);                        \
  if (!n) {                                        \
    printf("missing %s\n", #n);                    \
    return 3;                                      \
  }

int main(int argc, char **argv) {
  if (argc < 7) {
    fprintf(stderr, "usage: host SO GUID RESOURCES_URI STEPS H VR...\n");
    return 2;
  }
  void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) {
    printf("dlopen failed: %s\n", dlerror());
    return 3;
  }
  SYM(fmi2GetVersionTYPE, fmi2GetVersion)
  SYM(fmi2InstantiateTYPE, fmi2Instantiate)
  SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
  SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
  SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode)
  SYM(fmi2DoStepTYPE, fmi2DoStep)
  SYM(fmi2GetRealTYPE, fmi2GetReal)
  SYM(fmi2TerminateTYPE, fmi2Terminate)
  SYM(fmi2FreeInstanceTYPE, fmi2FreeInstance)
  printf("version %s\n", fmi2GetVersion());
  /* static: the FMU may keep the pointer until fmi2FreeInstance */
  static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Component c = fmi2Instantiate("native", fmi2CoSimulation, argv[2], argv[3], &cb,
                                    fmi2False, fmi2False);
  if (!c) {
    printf("instantiate failed\n");
    return 4;
  }
  int steps = atoi(argv[4]);
  double hh = atof(argv[5]);
  if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
      fmi2EnterInitializationMode(c) > fmi2Warning ||
      fmi2ExitInitializationMode(c) > fmi2Warning) {
    printf("initialization failed\n");
    return 5;
  }
  for (int k = 0; k < steps; k++) {
    if (fmi2DoStep(c, k * hh, hh, fmi2True) > fmi2Warning) {
      printf("step %d failed\n", k);
      return 6;
    }
  }
  for (int i = 6; i < argc; i++) {
    fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
    double v = 0.0;
    if (fmi2GetReal(c, &vr, 1, &v) > fmi2Warning) {
      printf("getReal %u failed\n", vr);
      return 7;
    }
    printf("value %u %.17g\n", vr, v);
  }
  if (fmi2Terminate(c) > fmi2Warning) {
    printf("terminate failed\n");
    return 7;
  }
  fmi2FreeInstance(c);
  printf("done\n");
  fflush(stdout);
  return 0;
}
