/*
 * A native FMI 2.0 host (no Python in the process, dlopen(RTLD_NOW | RTLD_LOCAL)) that runs a
 * sequence of calls on one instance and prints the status of each: the FMU error cases of
 * issue 11 from C (docs/fmu_errors.md).
 *
 *   fault_host SO GUID RESOURCES_URI LOGGING_ON OP...
 *
 * OPs: inst, setup, enter, exit, step:T:H, setr:VR:VALUE (VALUE may be nan), seti:VR:VALUE,
 * setb:VR:VALUE, getr:VR, geti:VR, terminated (fmi2GetBooleanStatus), term, reset,
 * nolog (fmi2SetDebugLogging off), free,
 * instat:LOCATION (fmi2Instantiate with that resource location, the rest of the OP, which may
 * be empty), inst0:WHAT (with NULL for WHAT = name, guid or location),
 * null:FUNC:NVR:WHICH (FUNC, a Get/Set of the four types, with NULL for WHICH = vr, value or
 * both, and nvr = NVR; a status inquiry fmi2Get*Status with a NULL out-pointer),
 * state:FUNC (an FMU-state function with valid arguments), cancel (fmi2CancelStep),
 * cycles:N (N more instances, each instantiated,
 * initialized, stepped once, terminated and freed; prints the growth of the resident set
 * size over the last N - N/10 of them, in bytes per cycle). A call prints "call OP STATUS [VALUE]", a log message
 * "log [STATUS] CATEGORY: MESSAGE". After the last OP it prints "done" and returns 0 from main,
 * so that the process exits through every library's destructors. Usage errors return 2, a
 * missing symbol or library 3.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
  va_list ap;
  (void)env;
  (void)name;
  printf("log [%d] %s: ", (int)status, category ? category : "");
  va_start(ap, message);
  vprintf(message, ap);
  va_end(ap);
  printf("\n");
  fflush(stdout);
}

static long rss_bytes(void) {
  long pages = 0, resident = 0;
  FILE *f = fopen("/proc/self/statm", "r");
  if (f) {
    if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = 0;
    fclose(f);
  }
  return resident * sysconf(_SC_PAGESIZE);
}

#define SYM(T, n)                     \
  T *n = (T *)dlsym(h, #n);           \
  if (!n) {                           \
    printf("missing %s\n", #n);       \
    return 3;                         \
  }

int main(int argc, char **argv) {
  if (argc < 5) {
    fprintf(stderr, "usage: fault_host SO GUID RESOURCES_URI LOGGING_ON OP...\n");
    return 2;
  }
  void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) {
    printf("dlopen failed: %s\n", dlerror());
    return 3;
  }
  SYM(fmi2InstantiateTYPE, fmi2Instantiate)
  SYM(fmi2SetupExperimentTYPE, fmi2SetupExperiment)
  SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
  SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode)
  SYM(fmi2DoStepTYPE, fmi2DoStep)
  SYM(fmi2SetRealTYPE, fmi2SetReal)
  SYM(fmi2SetIntegerTYPE, fmi2SetInteger)
  SYM(fmi2SetBooleanTYPE, fmi2SetBoolean)
  SYM(fmi2GetRealTYPE, fmi2GetReal)
  SYM(fmi2GetIntegerTYPE, fmi2GetInteger)
  SYM(fmi2GetBooleanStatusTYPE, fmi2GetBooleanStatus)
  SYM(fmi2SetDebugLoggingTYPE, fmi2SetDebugLogging)
  SYM(fmi2TerminateTYPE, fmi2Terminate)
  SYM(fmi2ResetTYPE, fmi2Reset)
  SYM(fmi2FreeInstanceTYPE, fmi2FreeInstance)
  SYM(fmi2SetStringTYPE, fmi2SetString)
  SYM(fmi2GetBooleanTYPE, fmi2GetBoolean)
  SYM(fmi2GetStringTYPE, fmi2GetString)
  SYM(fmi2GetStatusTYPE, fmi2GetStatus)
  SYM(fmi2GetRealStatusTYPE, fmi2GetRealStatus)
  SYM(fmi2GetIntegerStatusTYPE, fmi2GetIntegerStatus)
  SYM(fmi2GetStringStatusTYPE, fmi2GetStringStatus)
  SYM(fmi2CancelStepTYPE, fmi2CancelStep)
  SYM(fmi2GetFMUstateTYPE, fmi2GetFMUstate)
  SYM(fmi2SetFMUstateTYPE, fmi2SetFMUstate)
  SYM(fmi2FreeFMUstateTYPE, fmi2FreeFMUstate)
  SYM(fmi2SerializedFMUstateSizeTYPE, fmi2SerializedFMUstateSize)
  SYM(fmi2SerializeFMUstateTYPE, fmi2SerializeFMUstate)
  SYM(fmi2DeSerializeFMUstateTYPE, fmi2DeSerializeFMUstate)
  /* static: the FMU may keep the pointer until fmi2FreeInstance */
  static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Boolean logging = atoi(argv[4]) ? fmi2True : fmi2False;
  fmi2Component c = NULL;
  for (int i = 5; i < argc; i++) {
    char op[64];
    double a = 0.0, b = 0.0;
    const char *arg = strchr(argv[i], ':');
    size_t n = arg ? (size_t)(arg - argv[i]) : strlen(argv[i]);
    if (n >= sizeof op) return 2;
    memcpy(op, argv[i], n);
    op[n] = '\0';
    unsigned vr = 0;
    if (arg) {
      vr = (unsigned)strtoul(arg + 1, NULL, 10);
      a = strtod(arg + 1, NULL);
      const char *second = strchr(arg + 1, ':');
      if (second) b = strtod(second + 1, NULL);
    }
    fmi2ValueReference ref = vr;
    fmi2Status st;
    if (!strcmp(op, "inst")) {
      c = fmi2Instantiate("native", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, logging);
      st = c ? fmi2OK : fmi2Fatal;
    } else if (!strcmp(op, "instat")) {
      fmi2Component d = fmi2Instantiate("native", fmi2CoSimulation, argv[2], arg ? arg + 1 : "",
                                        &cb, fmi2False, logging);
      if (d) c = d;
      st = d ? fmi2OK : fmi2Fatal;
    } else if (!strcmp(op, "inst0")) {
      const char *what = arg ? arg + 1 : "";
      fmi2Component d = fmi2Instantiate(strcmp(what, "name") ? "native" : NULL, fmi2CoSimulation,
                                        strcmp(what, "guid") ? argv[2] : NULL,
                                        strcmp(what, "location") ? argv[3] : NULL, &cb,
                                        fmi2False, logging);
      if (d) c = d;
      st = d ? fmi2OK : fmi2Fatal;
    } else if (!strcmp(op, "null")) {
      /* null:FUNC:NVR:WHICH */
      char fn[64] = "", which[16] = "both";
      unsigned long nvr = 1;
      const char *q = arg ? arg + 1 : "";
      size_t k = strcspn(q, ":");
      if (k >= sizeof fn) return 2;
      memcpy(fn, q, k);
      fn[k] = '\0';
      if (q[k]) {
        char *end;
        nvr = strtoul(q + k + 1, &end, 10);
        if (*end == ':' && strlen(end + 1) < sizeof which) strcpy(which, end + 1);
      }
      static fmi2ValueReference vrs[8];
      static fmi2Real rv[8];
      static fmi2Integer iv[8];
      static fmi2Boolean bv[8];
      static fmi2String sv[8] = {"", "", "", "", "", "", "", ""};
      if (nvr > 8) return 2;
      int null_vr = strcmp(which, "value") != 0, null_v = strcmp(which, "vr") != 0;
      const fmi2ValueReference *v = null_vr ? NULL : vrs;
      if (!strcmp(fn, "fmi2SetReal")) st = fmi2SetReal(c, v, nvr, null_v ? NULL : rv);
      else if (!strcmp(fn, "fmi2SetInteger")) st = fmi2SetInteger(c, v, nvr, null_v ? NULL : iv);
      else if (!strcmp(fn, "fmi2SetBoolean")) st = fmi2SetBoolean(c, v, nvr, null_v ? NULL : bv);
      else if (!strcmp(fn, "fmi2SetString")) st = fmi2SetString(c, v, nvr, null_v ? NULL : sv);
      else if (!strcmp(fn, "fmi2GetReal")) st = fmi2GetReal(c, v, nvr, null_v ? NULL : rv);
      else if (!strcmp(fn, "fmi2GetInteger")) st = fmi2GetInteger(c, v, nvr, null_v ? NULL : iv);
      else if (!strcmp(fn, "fmi2GetBoolean")) st = fmi2GetBoolean(c, v, nvr, null_v ? NULL : bv);
      else if (!strcmp(fn, "fmi2GetString")) st = fmi2GetString(c, v, nvr, null_v ? NULL : sv);
      else if (!strcmp(fn, "fmi2GetStatus")) st = fmi2GetStatus(c, fmi2DoStepStatus, NULL);
      else if (!strcmp(fn, "fmi2GetRealStatus"))
        st = fmi2GetRealStatus(c, fmi2LastSuccessfulTime, NULL);
      else if (!strcmp(fn, "fmi2GetIntegerStatus"))
        st = fmi2GetIntegerStatus(c, fmi2DoStepStatus, NULL);
      else if (!strcmp(fn, "fmi2GetBooleanStatus"))
        st = fmi2GetBooleanStatus(c, fmi2Terminated, NULL);
      else if (!strcmp(fn, "fmi2GetStringStatus"))
        st = fmi2GetStringStatus(c, fmi2PendingStatus, NULL);
      else {
        fprintf(stderr, "unknown function %s\n", fn);
        return 2;
      }
    } else if (!strcmp(op, "state")) {
      const char *fn = arg ? arg + 1 : "";
      fmi2FMUstate state = NULL;
      size_t size = 0;
      fmi2Byte bytes[16] = {0};
      if (!strcmp(fn, "get")) st = fmi2GetFMUstate(c, &state);
      else if (!strcmp(fn, "set")) st = fmi2SetFMUstate(c, state);
      else if (!strcmp(fn, "free")) st = fmi2FreeFMUstate(c, &state);
      else if (!strcmp(fn, "size")) st = fmi2SerializedFMUstateSize(c, state, &size);
      else if (!strcmp(fn, "serialize")) st = fmi2SerializeFMUstate(c, state, bytes, sizeof bytes);
      else if (!strcmp(fn, "deserialize"))
        st = fmi2DeSerializeFMUstate(c, bytes, sizeof bytes, &state);
      else {
        fprintf(stderr, "unknown state function %s\n", fn);
        return 2;
      }
    } else if (!strcmp(op, "cancel")) {
      st = fmi2CancelStep(c);
    } else if (!strcmp(op, "setup")) {
      st = fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    } else if (!strcmp(op, "enter")) {
      st = fmi2EnterInitializationMode(c);
    } else if (!strcmp(op, "exit")) {
      st = fmi2ExitInitializationMode(c);
    } else if (!strcmp(op, "step")) {
      st = fmi2DoStep(c, a, b, fmi2True);
    } else if (!strcmp(op, "setr")) {
      fmi2Real v = b;
      st = fmi2SetReal(c, &ref, 1, &v);
    } else if (!strcmp(op, "seti")) {
      fmi2Integer v = (fmi2Integer)b;
      st = fmi2SetInteger(c, &ref, 1, &v);
    } else if (!strcmp(op, "setb")) {
      fmi2Boolean v = b != 0.0 ? fmi2True : fmi2False;
      st = fmi2SetBoolean(c, &ref, 1, &v);
    } else if (!strcmp(op, "getr")) {
      fmi2Real v = 0.0;
      st = fmi2GetReal(c, &ref, 1, &v);
      printf("call %s %d %.17g\n", argv[i], (int)st, v);
      continue;
    } else if (!strcmp(op, "geti")) {
      fmi2Integer v = 0;
      st = fmi2GetInteger(c, &ref, 1, &v);
      printf("call %s %d %d\n", argv[i], (int)st, (int)v);
      continue;
    } else if (!strcmp(op, "terminated")) {
      fmi2Boolean v = fmi2False;
      st = fmi2GetBooleanStatus(c, fmi2Terminated, &v);
      printf("call %s %d %d\n", argv[i], (int)st, (int)v);
      continue;
    } else if (!strcmp(op, "nolog")) {
      st = fmi2SetDebugLogging(c, fmi2False, 0, NULL);
    } else if (!strcmp(op, "term")) {
      st = fmi2Terminate(c);
    } else if (!strcmp(op, "reset")) {
      st = fmi2Reset(c);
    } else if (!strcmp(op, "cycles")) {
      long warm = (long)vr / 10, rss0 = 0;
      st = fmi2OK;
      for (long k = 0; k < (long)vr && st <= fmi2Warning; k++) {
        if (k == warm) rss0 = rss_bytes();
        fmi2Component d = fmi2Instantiate("cycle", fmi2CoSimulation, argv[2], argv[3], &cb,
                                          fmi2False, logging);
        if (!d) {
          st = fmi2Fatal;
          break;
        }
        st = fmi2SetupExperiment(d, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        if (st <= fmi2Warning) st = fmi2EnterInitializationMode(d);
        if (st <= fmi2Warning) st = fmi2ExitInitializationMode(d);
        if (st <= fmi2Warning) st = fmi2DoStep(d, 0.0, 1e-3, fmi2True);
        if (st <= fmi2Warning) st = fmi2Terminate(d);
        fmi2FreeInstance(d);
      }
      printf("call %s %d %.1f\n", argv[i], (int)st,
             (double)(rss_bytes() - rss0) / (double)((long)vr - warm));
      continue;
    } else if (!strcmp(op, "free")) {
      fmi2FreeInstance(c); /* c is kept: the next calls use the freed instance */
      st = fmi2OK;
    } else {
      fprintf(stderr, "unknown op %s\n", argv[i]);
      return 2;
    }
    printf("call %s %d\n", argv[i], (int)st);
    fflush(stdout);
  }
  printf("done\n");
  fflush(stdout);
  return 0;
}
