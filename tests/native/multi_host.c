/*
 * Several FMUs in one native process (as a C co-simulation master has them), no Python in it.
 *
 *   multi_host STEPS H SO GUID RESOURCES_URI [SO GUID RESOURCES_URI ...]
 *
 * Loads each binary with dlopen(RTLD_NOW | RTLD_LOCAL), instantiates and initializes every FMU,
 * steps them all STEPS times by H (inputs at their start values), terminates and frees them,
 * prints "done" and returns 0 from main. Any failure returns 3..6.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

#define MAX_FMUS 16

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
  (void)env;
  (void)category;
  printf("log %s [%d]: %s\n", name ? name : "?", (int)status, message);
}

static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};

typedef struct {
  fmi2Component c;
  fmi2DoStepTYPE *step;
  fmi2TerminateTYPE *terminate;
  fmi2FreeInstanceTYPE *free_instance;
} Fmu;

int main(int argc, char **argv) {
  if (argc < 6 || (argc - 3) % 3 != 0 || (argc - 3) / 3 > MAX_FMUS) {
    fprintf(stderr, "usage: multi_host STEPS H SO GUID RESOURCES_URI...\n");
    return 2;
  }
  int steps = atoi(argv[1]), n = (argc - 3) / 3;
  double h = atof(argv[2]);
  Fmu fmu[MAX_FMUS];
  for (int i = 0; i < n; i++) {
    char **a = argv + 3 + 3 * i;
    void *lib = dlopen(a[0], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
      printf("dlopen failed: %s\n", dlerror());
      return 3;
    }
    fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)dlsym(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter =
        (fmi2EnterInitializationModeTYPE *)dlsym(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *leave =
        (fmi2ExitInitializationModeTYPE *)dlsym(lib, "fmi2ExitInitializationMode");
    fmu[i].step = (fmi2DoStepTYPE *)dlsym(lib, "fmi2DoStep");
    fmu[i].terminate = (fmi2TerminateTYPE *)dlsym(lib, "fmi2Terminate");
    fmu[i].free_instance = (fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance");
    if (!inst || !setup || !enter || !leave || !fmu[i].step || !fmu[i].terminate ||
        !fmu[i].free_instance) {
      printf("missing functions in %s\n", a[0]);
      return 3;
    }
    fmu[i].c = inst(a[0], fmi2CoSimulation, a[1], a[2], &cb, fmi2False, fmi2False);
    if (!fmu[i].c) {
      printf("instantiate failed: %s\n", a[0]);
      return 4;
    }
    if (setup(fmu[i].c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
        enter(fmu[i].c) > fmi2Warning || leave(fmu[i].c) > fmi2Warning) {
      printf("initialization failed: %s\n", a[0]);
      return 5;
    }
  }
  for (int k = 0; k < steps; k++)
    for (int i = 0; i < n; i++)
      if (fmu[i].step(fmu[i].c, k * h, h, fmi2True) > fmi2Warning) {
        printf("step %d of FMU %d failed\n", k, i);
        return 6;
      }
  for (int i = 0; i < n; i++) {
    fmu[i].terminate(fmu[i].c);
    fmu[i].free_instance(fmu[i].c);
  }
  printf("done\n");
  fflush(stdout);
  return 0;
}
