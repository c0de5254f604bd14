/*
 * A minimal FMI 2.0 co-simulation master in C, with its own declarations of the FMI
 * functions it calls (no FMI headers needed). It unpacks an FMU (a zip archive, read with
 * zlib's inflate) into a temporary folder, reads the model identifier, the GUID and the
 * variables from modelDescription.xml, loads the binary with dlopen, instantiates it, sets
 * parameters and constant inputs, steps it with a fixed communication step, prints the
 * requested outputs as CSV, and frees it.
 *
 * Usage:
 *   host FMU STEP N_STEPS [options...]
 * FMU is a .fmu file (unpacked into $TMPDIR, removed at the end) or an unpacked FMU folder.
 * Options (VAR is a variable name, or a value reference as a number):
 *   -r VAR=VALUE  set a Real before initialisation ends (parameter or input)
 *   -i VAR=VALUE  set an Integer before initialisation ends
 *   -s VAR=VALUE  set a String before initialisation ends
 *   -o VAR        print this output (Real, Integer or Boolean) after every step (repeatable)
 * Output: a header line "time,VAR,...", then one line per step with %.17g. Log messages of
 * the FMU go to stderr. Exit status: 0 ok, 1 usage, 2 load error, 3 FMI error, 4 discard.
 * The process ends with _exit() (see the end of main).
 *
 * Running a pythonfmu FMU needs libpython preloaded (LD_PRELOAD) and PYTHONPATH pointing at
 * the site-packages that hold numpy/scipy (see the README).
 *
 * Build: cc -std=c99 -O2 -o host host.c -ldl -lz
 */
#define _XOPEN_SOURCE 700
#include <dlfcn.h>
#include <errno.h>
#include <ftw.h>
#include <limits.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

/* ---- FMI 2.0 types (fmi2TypesPlatform.h / fmi2FunctionTypes.h, re-declared) ---------- */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);
typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef const char *(*fmi2GetVersionTYPE)(void);
typedef fmi2Component (*fmi2InstantiateTYPE)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                              const fmi2CallbackFunctions *, fmi2Boolean,
                                              fmi2Boolean);
typedef void (*fmi2FreeInstanceTYPE)(fmi2Component);
typedef fmi2Status (*fmi2SetupExperimentTYPE)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                              fmi2Boolean, fmi2Real);
typedef fmi2Status (*fmi2ComponentOnlyTYPE)(fmi2Component);
typedef fmi2Status (*fmi2SetRealTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                      const fmi2Real[]);
typedef fmi2Status (*fmi2SetIntegerTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                         const fmi2Integer[]);
typedef fmi2Status (*fmi2SetStringTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                        const fmi2String[]);
typedef fmi2Status (*fmi2GetRealTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                      fmi2Real[]);
typedef fmi2Status (*fmi2GetIntegerTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                         fmi2Integer[]);
typedef fmi2Status (*fmi2GetBooleanTYPE)(fmi2Component, const fmi2ValueReference[], size_t,
                                         fmi2Boolean[]);
typedef fmi2Status (*fmi2DoStepTYPE)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

/* ---- callbacks ------------------------------------------------------------------------ */
static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    static const char *names[] = {"OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"};
    char buf[4096];
    va_list args;
    (void)env;
    va_start(args, message);
    vsnprintf(buf, sizeof buf, message ? message : "", args);
    va_end(args);
    fprintf(stderr, "[%s] %s (%s): %s\n", (unsigned)status < 6 ? names[status] : "?",
            instance ? instance : "", category ? category : "", buf);
}

/* ---- files ---------------------------------------------------------------------------- */
#define MAX_FILE (1L << 30) /* largest file read into memory: 1 GiB */

/* The whole file, NUL-terminated, in a malloc'ed buffer (*size its length); NULL on error. */
static char *read_file(const char *path, size_t *size) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    char *data = NULL;
    long n = -1;
    if (fseek(f, 0, SEEK_END) == 0) n = ftell(f);
    if (n >= 0 && n <= MAX_FILE && fseek(f, 0, SEEK_SET) == 0) {
        data = malloc((size_t)n + 1);
        if (data && fread(data, 1, (size_t)n, f) != (size_t)n) {
            free(data);
            data = NULL;
        }
    }
    fclose(f);
    if (data) {
        data[n] = '\0';
        *size = (size_t)n;
    }
    return data;
}

/* mkdir -p of the folders in path up to its last '/' (path is modified and restored). */
static int make_parents(char *path) {
    for (char *p = strchr(path + 1, '/'); p; p = strchr(p + 1, '/')) {
        *p = '\0';
        int bad = mkdir(path, 0755) != 0 && errno != EEXIST;
        *p = '/';
        if (bad) return -1;
    }
    return 0;
}

static int remove_entry(const char *path, const struct stat *st, int flag, struct FTW *ftw) {
    (void)st;
    (void)flag;
    (void)ftw;
    return remove(path);
}

/* ---- unzip (PKWARE APPNOTE: end of central directory, central and local headers) ------ */
static unsigned rd16(const unsigned char *p) { return p[0] | (unsigned)p[1] << 8; }
static uint32_t rd32(const unsigned char *p) {
    return p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* A member name that stays inside the target folder (no absolute path, no ".."). */
static int safe_name(const char *name) {
    if (name[0] == '/' || name[0] == '\0' || strchr(name, '\\')) return 0;
    for (const char *p = name; *p; p = strchr(p, '/') ? strchr(p, '/') + 1 : p + strlen(p)) {
        if (p[0] == '.' && p[1] == '.' && (p[2] == '/' || p[2] == '\0')) return 0;
    }
    return 1;
}

/* Inflate (method 8) or copy (method 0) one member into a new buffer of usize bytes. */
static unsigned char *extract_member(const unsigned char *src, uint32_t csize, uint32_t usize,
                                     unsigned method) {
    unsigned char *out = malloc(usize ? usize : 1);
    if (!out) return NULL;
    if (method == 0 && csize == usize) {
        memcpy(out, src, usize);
        return out;
    }
    z_stream zs;
    memset(&zs, 0, sizeof zs);
    if (method != 8 || inflateInit2(&zs, -MAX_WBITS) != Z_OK) {
        free(out);
        return NULL;
    }
    zs.next_in = (unsigned char *)src;
    zs.avail_in = csize;
    zs.next_out = out;
    zs.avail_out = usize;
    int rc = inflate(&zs, Z_FINISH);
    inflateEnd(&zs);
    if (rc != Z_STREAM_END || zs.total_out != usize) {
        free(out);
        return NULL;
    }
    return out;
}

/* Write the one member whose central directory entry is at cd into folder dir. */
static int unzip_member(const unsigned char *zip, size_t size, const unsigned char *cd,
                        const char *dir) {
    unsigned method = rd16(cd + 10), nlen = rd16(cd + 28);
    uint32_t crc = rd32(cd + 16), csize = rd32(cd + 20), usize = rd32(cd + 24);
    uint32_t off = rd32(cd + 42);
    char name[1024], path[PATH_MAX];
    if (nlen == 0 || nlen >= sizeof name) return -1;
    memcpy(name, cd + 46, nlen);
    name[nlen] = '\0';
    if (!safe_name(name)) {
        fprintf(stderr, "host: unsafe member name in the FMU: %s\n", name);
        return -1;
    }
    if (csize == 0xFFFFFFFFu || usize == 0xFFFFFFFFu || off == 0xFFFFFFFFu) {
        fprintf(stderr, "host: %s: ZIP64 members are not supported\n", name);
        return -1;
    }
    if (snprintf(path, sizeof path, "%s/%s", dir, name) >= (int)sizeof path) return -1;
    if (make_parents(path) != 0) return -1;
    if (name[nlen - 1] == '/') return 0; /* a folder: made above */
    if ((size_t)off + 30 > size || rd32(zip + off) != 0x04034b50u) return -1;
    size_t data = (size_t)off + 30 + rd16(zip + off + 26) + rd16(zip + off + 28);
    if (data + csize > size) return -1;
    unsigned char *out = extract_member(zip + data, csize, usize, method);
    if (!out) {
        fprintf(stderr, "host: cannot extract %s (method %u)\n", name, method);
        return -1;
    }
    int rc = crc32(0L, out, usize) == crc ? 0 : -1;
    FILE *f = rc == 0 ? fopen(path, "wb") : NULL;
    if (!f || fwrite(out, 1, usize, f) != usize) rc = -1;
    if (f && fclose(f) != 0) rc = -1;
    free(out);
    if (rc != 0) fprintf(stderr, "host: cannot write %s (or its CRC is wrong)\n", path);
    return rc;
}

/* Unpack the zip archive at path into the existing folder dir; 0 on success. */
static int unzip(const char *path, const char *dir) {
    size_t size = 0;
    unsigned char *zip = (unsigned char *)read_file(path, &size);
    if (!zip) {
        fprintf(stderr, "host: cannot read %s\n", path);
        return -1;
    }
    /* the end of central directory record: 22 bytes and a comment of up to 65535 */
    size_t eocd = 0;
    int found = 0;
    for (size_t k = size >= 22 ? size - 22 : 0; size >= 22; k--) {
        if (rd32(zip + k) == 0x06054b50u) {
            eocd = k;
            found = 1;
            break;
        }
        if (k == 0 || size - k > 22 + 65535) break;
    }
    int rc = found ? 0 : -1;
    unsigned n = found ? rd16(zip + eocd + 10) : 0;
    size_t cd = found ? rd32(zip + eocd + 16) : 0;
    for (unsigned k = 0; rc == 0 && k < n; k++) {
        if (cd + 46 > size || rd32(zip + cd) != 0x02014b50u) {
            rc = -1;
            break;
        }
        rc = unzip_member(zip, size, zip + cd, dir);
        cd += 46 + rd16(zip + cd + 28) + rd16(zip + cd + 30) + rd16(zip + cd + 32);
    }
    if (rc != 0) fprintf(stderr, "host: %s is not a readable FMU (zip) archive\n", path);
    free(zip);
    return rc;
}

/* ---- modelDescription.xml (attribute scan; enough for well-formed FMI 2.0 files) ------ */
typedef struct {
    char name[512];
    fmi2ValueReference vr;
    char type[16]; /* Real, Integer, Boolean, String, Enumeration */
} Variable;

/* Copy the value of attribute attr of the tag starting at tag into out; 0 if found. */
static int attribute(const char *tag, const char *attr, char *out, size_t n) {
    const char *end = strchr(tag, '>');
    size_t len = strlen(attr);
    for (const char *p = tag; end && (p = strstr(p, attr)) && p < end; p += len) {
        if ((p[-1] == ' ' || p[-1] == '\n' || p[-1] == '\t' || p[-1] == '\r') &&
            p[len] == '=' && p[len + 1] == '"') {
            const char *v = p + len + 2, *q = strchr(v, '"');
            if (!q || (size_t)(q - v) >= n) return -1;
            memcpy(out, v, (size_t)(q - v));
            out[q - v] = '\0';
            return 0;
        }
    }
    return -1;
}

/* Every ScalarVariable of the model description xml; the number found, -1 on error. */
static long read_variables(const char *xml, Variable **vars) {
    long n = 0, cap = 0;
    *vars = NULL;
    for (const char *p = strstr(xml, "<ScalarVariable"); p; p = strstr(p + 1, "<ScalarVariable")) {
        char vr[32];
        if (n == cap) {
            Variable *grown = realloc(*vars, (size_t)(cap = cap ? 2 * cap : 256) * sizeof **vars);
            if (!grown) return -1;
            *vars = grown;
        }
        Variable *v = &(*vars)[n];
        const char *child = strchr(p, '>');
        if (!child || attribute(p, "name", v->name, sizeof v->name) != 0 ||
            attribute(p, "valueReference", vr, sizeof vr) != 0)
            return -1;
        v->vr = (fmi2ValueReference)strtoul(vr, NULL, 10);
        child = strchr(child, '<');
        if (!child || sscanf(child, "<%15[A-Za-z]", v->type) != 1) return -1;
        n++;
    }
    return n;
}

/* The variable named (or numbered) key; NULL if there is none. */
static const Variable *find_variable(const Variable *vars, long n, const char *key) {
    char *end;
    unsigned long vr = strtoul(key, &end, 10);
    for (long k = 0; k < n; k++) {
        if (*end == '\0' && end != key ? vars[k].vr == vr : !strcmp(vars[k].name, key))
            return &vars[k];
    }
    return NULL;
}

/* ---- command line --------------------------------------------------------------------- */
#define MAX_ITEMS 64

typedef struct {
    fmi2ValueReference rvr[MAX_ITEMS], ivr[MAX_ITEMS], svr[MAX_ITEMS];
    fmi2Real rval[MAX_ITEMS];
    fmi2Integer ival[MAX_ITEMS];
    fmi2String sval[MAX_ITEMS];
    size_t nr, ni, ns, no;
    const Variable *out[MAX_ITEMS];
} Settings;

/* Parse the options argv[first..]; 0 on success (a message on stderr otherwise). */
static int parse_options(int argc, char **argv, int first, const Variable *vars, long nvars,
                         Settings *s) {
    for (int k = first; k < argc; k += 2) {
        const char *opt = argv[k], *arg = k + 1 < argc ? argv[k + 1] : NULL;
        char key[512];
        const char *eq = arg ? strchr(arg, '=') : NULL;
        int set = strcmp(opt, "-o") != 0;
        size_t len = set ? (eq ? (size_t)(eq - arg) : sizeof key) : (arg ? strlen(arg) : 0);
        if (!arg || len == 0 || len >= sizeof key || s->nr >= MAX_ITEMS ||
            s->ni >= MAX_ITEMS || s->ns >= MAX_ITEMS || s->no >= MAX_ITEMS) {
            fprintf(stderr, "host: bad option %s %s\n", opt, arg ? arg : "(missing)");
            return -1;
        }
        memcpy(key, arg, len);
        key[len] = '\0';
        const Variable *v = find_variable(vars, nvars, key);
        if (!v) {
            fprintf(stderr, "host: %s: the FMU has no variable %s\n", opt, key);
            return -1;
        }
        char *end = NULL;
        if (!strcmp(opt, "-r") && !strcmp(v->type, "Real")) {
            s->rvr[s->nr] = v->vr;
            s->rval[s->nr++] = strtod(eq + 1, &end);
        } else if (!strcmp(opt, "-i") && !strcmp(v->type, "Integer")) {
            s->ivr[s->ni] = v->vr;
            s->ival[s->ni++] = (fmi2Integer)strtol(eq + 1, &end, 10);
        } else if (!strcmp(opt, "-s") && !strcmp(v->type, "String")) {
            s->svr[s->ns] = v->vr;
            s->sval[s->ns++] = eq + 1;
        } else if (!set && (!strcmp(v->type, "Real") || !strcmp(v->type, "Integer") ||
                            !strcmp(v->type, "Boolean"))) {
            s->out[s->no++] = v;
        } else {
            fprintf(stderr, "host: option %s does not fit %s (a %s variable)\n", opt, key,
                    v->type);
            return -1;
        }
        if (end && (end == eq + 1 || *end != '\0')) {
            fprintf(stderr, "host: %s %s: not a number\n", opt, arg);
            return -1;
        }
    }
    return 0;
}

/* Print one line: time and the requested outputs; 0 on success. */
static int print_outputs(double t, const Settings *s, fmi2Component c, fmi2GetRealTYPE getReal,
                         fmi2GetIntegerTYPE getInteger, fmi2GetBooleanTYPE getBoolean) {
    printf("%.17g", t);
    for (size_t k = 0; k < s->no; k++) {
        const Variable *v = s->out[k];
        fmi2Real r = 0.0;
        fmi2Integer i = 0;
        fmi2Boolean b = 0;
        fmi2Status st;
        if (!strcmp(v->type, "Real")) st = getReal(c, &v->vr, 1, &r);
        else if (!strcmp(v->type, "Integer")) st = getInteger(c, &v->vr, 1, &i);
        else st = getBoolean(c, &v->vr, 1, &b);
        if (st != fmi2OK) return -1;
        if (!strcmp(v->type, "Real")) printf(",%.17g", r);
        else printf(",%d", !strcmp(v->type, "Integer") ? i : (b ? 1 : 0));
    }
    printf("\n");
    return 0;
}

/* ---- the co-simulation ---------------------------------------------------------------- */
typedef struct {
    fmi2GetVersionTYPE getVersion;
    fmi2InstantiateTYPE instantiate;
    fmi2FreeInstanceTYPE freeInstance;
    fmi2SetupExperimentTYPE setup;
    fmi2ComponentOnlyTYPE enterInit, exitInit, terminate;
    fmi2SetRealTYPE setReal;
    fmi2SetIntegerTYPE setInteger;
    fmi2SetStringTYPE setString;
    fmi2GetRealTYPE getReal;
    fmi2GetIntegerTYPE getInteger;
    fmi2GetBooleanTYPE getBoolean;
    fmi2DoStepTYPE doStep;
} Api;

static void *load(void *lib, const char *name, int *missing) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "host: missing symbol %s: %s\n", name, dlerror());
        *missing = 1;
    }
    return f;
}

/* The FMI functions of lib; 0 if every one is there. */
static int load_api(void *lib, Api *a) {
    int missing = 0;
    a->getVersion = (fmi2GetVersionTYPE)load(lib, "fmi2GetVersion", &missing);
    a->instantiate = (fmi2InstantiateTYPE)load(lib, "fmi2Instantiate", &missing);
    a->freeInstance = (fmi2FreeInstanceTYPE)load(lib, "fmi2FreeInstance", &missing);
    a->setup = (fmi2SetupExperimentTYPE)load(lib, "fmi2SetupExperiment", &missing);
    a->enterInit = (fmi2ComponentOnlyTYPE)load(lib, "fmi2EnterInitializationMode", &missing);
    a->exitInit = (fmi2ComponentOnlyTYPE)load(lib, "fmi2ExitInitializationMode", &missing);
    a->terminate = (fmi2ComponentOnlyTYPE)load(lib, "fmi2Terminate", &missing);
    a->setReal = (fmi2SetRealTYPE)load(lib, "fmi2SetReal", &missing);
    a->setInteger = (fmi2SetIntegerTYPE)load(lib, "fmi2SetInteger", &missing);
    a->setString = (fmi2SetStringTYPE)load(lib, "fmi2SetString", &missing);
    a->getReal = (fmi2GetRealTYPE)load(lib, "fmi2GetReal", &missing);
    a->getInteger = (fmi2GetIntegerTYPE)load(lib, "fmi2GetInteger", &missing);
    a->getBoolean = (fmi2GetBooleanTYPE)load(lib, "fmi2GetBoolean", &missing);
    a->doStep = (fmi2DoStepTYPE)load(lib, "fmi2DoStep", &missing);
    return missing;
}

/* Instantiate, initialise and step the FMU unpacked in dir; the exit status. */
static int run(const char *dir, const char *model, const char *guid, double step, long n_steps,
               const Settings *s) {
    char path[PATH_MAX + 64], uri[PATH_MAX + 32];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    Api a;
    if (!lib) {
        fprintf(stderr, "host: dlopen %s: %s\n", path, dlerror());
        return 2;
    }
    if (load_api(lib, &a) != 0) return 2;
    fprintf(stderr, "host: FMI version %s\n", a.getVersion());

    static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = a.instantiate("host", fmi2CoSimulation, guid, uri, &callbacks, 0, 1);
    if (!c) {
        fprintf(stderr, "host: fmi2Instantiate failed\n");
        return 2;
    }
    int rc = 0;
    fmi2Status st = a.setup(c, 0, 0.0, 0.0, 0, 0.0);
    if (st <= fmi2Warning) st = a.enterInit(c);
    if (st <= fmi2Warning && s->ni) st = a.setInteger(c, s->ivr, s->ni, s->ival);
    if (st <= fmi2Warning && s->nr) st = a.setReal(c, s->rvr, s->nr, s->rval);
    if (st <= fmi2Warning && s->ns) st = a.setString(c, s->svr, s->ns, s->sval);
    if (st <= fmi2Warning) st = a.exitInit(c);
    if (st > fmi2Warning) {
        fprintf(stderr, "host: initialisation failed with status %d\n", (int)st);
        rc = 3;
    }

    printf("time");
    for (size_t k = 0; k < s->no; k++) printf(",%s", s->out[k]->name);
    printf("\n");
    double t = 0.0;
    for (long k = 0; rc == 0 && k < n_steps; k++) {
        st = a.doStep(c, t, step, 1);
        if (st == fmi2Discard) rc = 4;
        else if (st != fmi2OK) rc = 3;
        if (st == fmi2OK) t += step; /* as FMPy does */
        if (st <= fmi2Discard &&
            print_outputs(t, s, c, a.getReal, a.getInteger, a.getBoolean) != 0) {
            rc = 3;
        }
    }
    if (rc == 4) fprintf(stderr, "host: fmi2DoStep at t = %.17g returned fmi2Discard\n", t);
    if (rc != 3) a.terminate(c);
    a.freeInstance(c);
    /* The library stays loaded: pythonfmu 0.7.0's binary cannot be unloaded safely (see the
     * end of main). */
    return rc;
}

int main(int argc, char **argv) {
    if (argc < 4 || (argc - 4) % 2 != 0) {
        fprintf(stderr, "usage: %s FMU STEP N_STEPS [-r VAR=X] [-i VAR=N] [-s VAR=TEXT] "
                        "[-o VAR]...\n  FMU: a .fmu file or an unpacked FMU folder; VAR: a "
                        "variable name or value reference\n", argv[0]);
        return 1;
    }
    char *end;
    double step = strtod(argv[2], &end);
    long n_steps = *end ? -1 : strtol(argv[3], &end, 10);
    if (*end || !(step > 0.0) || n_steps < 0) {
        fprintf(stderr, "host: STEP must be a number > 0 and N_STEPS an integer >= 0, got %s "
                        "%s\n", argv[2], argv[3]);
        return 1;
    }

    /* the FMU: unpack a .fmu file into a temporary folder, or use an unpacked folder */
    struct stat st;
    char dir[PATH_MAX], tmp[PATH_MAX] = "";
    if (stat(argv[1], &st) != 0) {
        fprintf(stderr, "host: %s: %s\n", argv[1], strerror(errno));
        return 2;
    }
    if (S_ISDIR(st.st_mode)) {
        if (!realpath(argv[1], dir)) return 2;
    } else {
        const char *base = getenv("TMPDIR");
        snprintf(tmp, sizeof tmp, "%s/fmu-host-XXXXXX", base && *base ? base : "/tmp");
        if (!mkdtemp(tmp) || !realpath(tmp, dir)) {
            fprintf(stderr, "host: cannot make a temporary folder %s\n", tmp);
            return 2;
        }
        if (unzip(argv[1], dir) != 0) {
            nftw(tmp, remove_entry, 16, FTW_DEPTH | FTW_PHYS);
            return 2;
        }
    }

    char md_path[PATH_MAX + 32], model[256] = "", guid[256] = "";
    snprintf(md_path, sizeof md_path, "%s/modelDescription.xml", dir);
    size_t md_size = 0;
    char *md = read_file(md_path, &md_size);
    Variable *vars = NULL;
    long nvars = md ? read_variables(md, &vars) : -1;
    const char *root = md ? strstr(md, "<fmiModelDescription") : NULL;
    const char *cs = md ? strstr(md, "<CoSimulation") : NULL;
    int rc = 0;
    if (nvars < 0 || !root || !cs || attribute(root, "guid", guid, sizeof guid) != 0 ||
        attribute(cs, "modelIdentifier", model, sizeof model) != 0) {
        fprintf(stderr, "host: %s: no co-simulation model description with a GUID, a model "
                        "identifier and variables\n", md_path);
        rc = 2;
    }
    Settings s;
    memset(&s, 0, sizeof s);
    if (rc == 0 && parse_options(argc, argv, 4, vars, nvars, &s) != 0) rc = 1;
    if (rc == 0) rc = run(dir, model, guid, step, n_steps, &s);

    fflush(stdout);
    if (*tmp) nftw(tmp, remove_entry, 16, FTW_DEPTH | FTW_PHYS);
    fflush(stderr);
    /* Leave with _exit, skipping exit handlers and library destructors: pythonfmu 0.7.0's
     * exit-time finalizer (finalizePythonInterpreter) reads its interpreter state after a
     * static destructor has freed it, corrupting the heap; with scipy loaded the process then
     * aborts in libgfortran's close_units ("free(): corrupted unsorted chunks"). dlclose has
     * the same problem, so the library stays loaded until the process ends. */
    _exit(rc);
}
