/*
 * trackcosim status shim for pythonfmu FMUs (FMI 2.0 Co-Simulation, linux64).
 *
 * This library is an FMU's binaries/linux64/<modelIdentifier>.so; the library pythonfmu
 * built is renamed next to it as <modelIdentifier>_pythonfmu.so (the "real" library).
 * Every FMI 2.0 CS function is exported here and forwarded to the real library, which
 * is opened at the first fmi2Instantiate (dlopen RTLD_NOW | RTLD_LOCAL, by the path of
 * this file from dladdr; every function looked up once).  The shim adds two things:
 *
 * 1. Statuses from log messages.  pythonfmu 0.7.0 turns every Python exception into
 *    fmi2Fatal and has no way to return fmi2Warning or fmi2Error.  The shim gives the
 *    real library its own logger and records the worst status logged during each call;
 *    every forwarded call returns
 *
 *        max(status returned by the real library, worst status logged during the call)
 *
 *    (fmi2Pending from the real library is kept unless a Discard or worse was logged).
 *    So a slave that logs an fmi2Error message and returns normally makes the call
 *    return fmi2Error, a logged fmi2Warning makes it return fmi2Warning.  FMI allows
 *    only fmi2SetFMUstate, fmi2Reset, fmi2Terminate, fmi2FreeInstance (and getters for
 *    diagnosis) after fmi2Error; the shim does not enforce that, it forwards every call
 *    and leaves the state machine to the slave.
 *
 *    The real library is always instantiated with loggingOn = fmi2True (pythonfmu drops
 *    every message otherwise, and the shim could not see the statuses), and its
 *    fmi2SetDebugLogging is always called with fmi2True and no categories.  What
 *    reaches the host's logger: every message of status fmi2Warning or worse; messages
 *    of status fmi2OK only if the host asked for logging (loggingOn at fmi2Instantiate,
 *    or later fmi2SetDebugLogging) and, if the host named categories, only those of the
 *    named categories ("logAll" selects all).  Messages are forwarded with the host's
 *    componentEnvironment and the instance name unchanged.  The message text of the
 *    real library is taken literally (pythonfmu 0.7.0 passes it as the printf format
 *    without arguments, so a '%' in a Python message was undefined behaviour); it
 *    reaches the host as a format string whose '%' are doubled.  A NULL category (the
 *    wrapper's own messages) becomes logStatus<Status> / logAll.
 *
 *    The fmi2Component the host gets is the shim's own instance (holding the real
 *    component, a copy of the host's callbacks and the worst status).
 *
 * 2. Python for non-Python hosts.  The real library needs the Py* symbols of libpython
 *    and an interpreter that finds its standard library and packages.  Before opening
 *    it, if Py_IsInitialized is not available globally (dlsym(RTLD_DEFAULT)), the shim
 *    opens libpython with RTLD_NOW | RTLD_GLOBAL: the path is $TRACKCOSIM_LIBPYTHON if
 *    set, else "libpython=" of resources/python-runtime.txt (written at build time).
 *    If Python is not yet initialized, PYTHONHOME and PYTHONPATH are set from "home="
 *    and "path=" of that file, each only if it is unset in the environment.  What was
 *    done is logged (status OK, category logAll); a failure makes fmi2Instantiate
 *    return NULL after an fmi2Error message saying what to set.
 *
 * libpython is never closed (an interpreter cannot be unloaded); the real library is
 * closed when this library is unloaded, as it would be without the shim.
 *
 * Written for trackcosim; build: cc -O2 -fPIC -shared -fvisibility=hidden -pthread
 * -o <id>.so tc_shim.c -ldl
 */
#define _GNU_SOURCE
#include "tc_shim.h"

#include <dirent.h>
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define EXPORT __attribute__((visibility("default")))
#define SHIM_MAGIC 0x7463736du /* "tcsm" */
#define SHIM "trackcosim shim: "

/* -- the real library --------------------------------------------------------------- */
typedef struct {
#define TC_POINTER(name, params, args) fmi2Status(*name) params;
    TC_SHIM_FORWARDED(TC_POINTER)
#undef TC_POINTER
    tc_fmi2Instantiate fmi2Instantiate;
    tc_fmi2FreeInstance fmi2FreeInstance;
    tc_fmi2SetDebugLogging fmi2SetDebugLogging;
} RealApi;

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static void *g_real;  /* handle of the real library, NULL until loaded */
static RealApi g_api; /* complete once g_real is set */

/* -- one instance ------------------------------------------------------------------- */
typedef struct {
    unsigned magic;
    fmi2Component real;
    fmi2CallbackFunctions host;  /* copy of the host's callbacks */
    fmi2CallbackFunctions inner; /* given to the real library: logger = shim_logger */
    int worst;                   /* worst status logged during the current call */
    fmi2Boolean logging_on;      /* what the host asked for */
    size_t n_categories;
    char **categories;
    int own_memory; /* allocated with calloc (the host gave no allocateMemory) */
} ShimInstance;

static ShimInstance *instance(fmi2Component c)
{
    ShimInstance *s = (ShimInstance *)c;
    return (s != NULL && s->magic == SHIM_MAGIC) ? s : NULL;
}

static fmi2Status combine(fmi2Status real, int worst)
{
    if (real == fmi2Pending)
        return worst >= fmi2Discard ? (fmi2Status)worst : real;
    return worst > (int)real ? (fmi2Status)worst : real;
}

static const char *status_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* -- logging ------------------------------------------------------------------------ */
/* Pass `text` literally: as a format string with every '%' doubled. */
static void forward_text(const fmi2CallbackFunctions *host, fmi2String name,
                         fmi2Status status, fmi2String category, const char *text)
{
    if (host == NULL || host->logger == NULL)
        return;
    if (category == NULL)
        category = status_category(status);
    if (strchr(text, '%') == NULL) {
        host->logger(host->componentEnvironment, name, status, category, text);
        return;
    }
    size_t n = strlen(text), extra = 0;
    for (const char *p = text; *p; ++p)
        extra += (*p == '%');
    char small[1024];
    char *buffer = n + extra + 1 <= sizeof small ? small : malloc(n + extra + 1);
    if (buffer == NULL) {
        host->logger(host->componentEnvironment, name, status, category, "%s", text);
        return;
    }
    char *out = buffer;
    for (const char *p = text; *p; ++p) {
        *out++ = *p;
        if (*p == '%')
            *out++ = '%';
    }
    *out = '\0';
    host->logger(host->componentEnvironment, name, status, category, buffer);
    if (buffer != small)
        free(buffer);
}

/* A message of the shim itself (OK messages only if the host asked for logging). */
static void shim_log(const fmi2CallbackFunctions *host, fmi2String name, fmi2Boolean logging_on,
                     fmi2Status status, const char *format, ...)
    __attribute__((format(printf, 5, 6)));

static void shim_log(const fmi2CallbackFunctions *host, fmi2String name, fmi2Boolean logging_on,
                     fmi2Status status, const char *format, ...)
{
    if (status < fmi2Warning && !logging_on)
        return;
    char text[4096];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    forward_text(host, name, status, status_category(status), text);
}

static int selected(const ShimInstance *s, fmi2Status status, fmi2String category)
{
    if (status >= fmi2Warning)
        return 1;
    if (!s->logging_on)
        return 0;
    if (s->n_categories == 0)
        return 1;
    for (size_t i = 0; i < s->n_categories; ++i)
        if (strcmp(s->categories[i], "logAll") == 0
            || (category != NULL && strcmp(s->categories[i], category) == 0))
            return 1;
    return 0;
}

/* The logger the real library gets; its componentEnvironment is the shim instance. */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    ShimInstance *s = instance(env);
    if (s == NULL)
        return;
    if (status >= fmi2Warning && status <= fmi2Fatal && (int)status > s->worst)
        s->worst = (int)status;
    if (selected(s, status, category))
        forward_text(&s->host, name, status, category, message != NULL ? message : "");
}

/* -- resources, python-runtime.txt ----------------------------------------------------- */
static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The local path of a file URI (file:///p, file://localhost/p, file:/p) or of a plain
 * absolute path, percent-decoded, without a trailing '/'; NULL if not local.  malloc'd. */
static char *uri_to_path(const char *uri)
{
    if (uri == NULL)
        return NULL;
    const char *p = uri;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0)
            p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    if (*p != '/')
        return NULL;
    char *path = malloc(strlen(p) + 1), *out = path;
    if (path == NULL)
        return NULL;
    for (; *p; ++p) {
        int hi, lo;
        if (*p == '%' && (hi = hex_value(p[1])) >= 0 && (lo = hex_value(p[2])) >= 0) {
            *out++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *out++ = *p;
        }
    }
    *out = '\0';
    while (out > path + 1 && out[-1] == '/')
        *--out = '\0';
    return path;
}

/* "file://" + path with ' ' as %20: all pythonfmu 0.7.0 decodes.  malloc'd. */
static char *path_to_uri(const char *path)
{
    size_t spaces = 0;
    for (const char *p = path; *p; ++p)
        spaces += (*p == ' ');
    char *uri = malloc(7 + strlen(path) + 2 * spaces + 1), *out = uri;
    if (uri == NULL)
        return NULL;
    out += sprintf(out, "file://");
    for (const char *p = path; *p; ++p) {
        if (*p == ' ') {
            memcpy(out, "%20", 3);
            out += 3;
        } else {
            *out++ = *p;
        }
    }
    *out = '\0';
    return uri;
}

typedef struct {
    int found;
    char *libpython, *home, *path;
} Runtime;

static void read_runtime(const char *resources, Runtime *rt)
{
    memset(rt, 0, sizeof *rt);
    if (resources == NULL)
        return;
    char file[PATH_MAX];
    if (snprintf(file, sizeof file, "%s/%s", resources, TC_SHIM_RUNTIME_FILE) >= (int)sizeof file)
        return;
    FILE *in = fopen(file, "r");
    if (in == NULL)
        return;
    rt->found = 1;
    char *line = NULL;
    size_t capacity = 0;
    while (getline(&line, &capacity, in) != -1) {
        line[strcspn(line, "\r\n")] = '\0';
        char *eq = strchr(line, '=');
        if (line[0] == '#' || eq == NULL)
            continue;
        *eq = '\0';
        char **slot = strcmp(line, "libpython") == 0 ? &rt->libpython
                      : strcmp(line, "home") == 0    ? &rt->home
                      : strcmp(line, "path") == 0    ? &rt->path
                                                     : NULL;
        if (slot != NULL && *slot == NULL && eq[1] != '\0')
            *slot = strdup(eq + 1);
    }
    free(line);
    fclose(in);
}

static void free_runtime(Runtime *rt)
{
    free(rt->libpython);
    free(rt->home);
    free(rt->path);
}

/* -- loading ---------------------------------------------------------------------- */
typedef struct {
    const fmi2CallbackFunctions *host;
    fmi2String name;
    fmi2Boolean logging_on;
} LogTo;

/* Make libpython's symbols global and its interpreter findable; 0 on success. */
static int prepare_python(const LogTo *to, const char *resources)
{
    Runtime rt;
    read_runtime(resources, &rt);
    void *symbol = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (symbol != NULL) {
        shim_log(to->host, to->name, to->logging_on, fmi2OK,
                 SHIM "libpython is already loaded in this process; not loading another");
    } else {
        const char *library = getenv(TC_SHIM_LIBPYTHON_ENV), *from = "$" TC_SHIM_LIBPYTHON_ENV;
        if (library == NULL || library[0] == '\0') {
            library = rt.libpython;
            from = "resources/" TC_SHIM_RUNTIME_FILE;
        }
        if (library == NULL) {
            shim_log(to->host, to->name, to->logging_on, fmi2Error,
                     SHIM "libpython is not loaded in this process and %s names none "
                     "(%s); set %s=/path/to/libpython3.X.so.1.0 or preload it",
                     "resources/" TC_SHIM_RUNTIME_FILE,
                     rt.found ? "no libpython= line" : "the file is missing",
                     TC_SHIM_LIBPYTHON_ENV);
            free_runtime(&rt);
            return -1;
        }
        if (dlopen(library, RTLD_NOW | RTLD_GLOBAL) == NULL
            || (symbol = dlsym(RTLD_DEFAULT, "Py_IsInitialized")) == NULL) {
            const char *why = dlerror();
            shim_log(to->host, to->name, to->logging_on, fmi2Error,
                     SHIM "cannot load libpython %s (from %s): %s; set %s to the libpython "
                     "of the Python the FMU was built with", library, from,
                     why != NULL ? why : "Py_IsInitialized not found", TC_SHIM_LIBPYTHON_ENV);
            free_runtime(&rt);
            return -1;
        }
        shim_log(to->host, to->name, to->logging_on, fmi2OK,
                 SHIM "loaded %s (from %s) with RTLD_GLOBAL", library, from);
    }
    int (*is_initialized)(void);
    *(void **)(&is_initialized) = symbol;
    if (!is_initialized()) {
        static const char *const names[] = {"PYTHONHOME", "PYTHONPATH"};
        const char *values[] = {rt.home, rt.path};
        for (int i = 0; i < 2; ++i) {
            const char *current = getenv(names[i]);
            if (current != NULL) {
                shim_log(to->host, to->name, to->logging_on, fmi2OK,
                         SHIM "Python is not initialized; keeping %s=%s from the environment",
                         names[i], current);
            } else if (values[i] != NULL) {
                setenv(names[i], values[i], 0);
                shim_log(to->host, to->name, to->logging_on, fmi2OK,
                         SHIM "Python is not initialized; set %s=%s (from resources/%s)",
                         names[i], values[i], TC_SHIM_RUNTIME_FILE);
            }
        }
    }
    free_runtime(&rt);
    return 0;
}

/* The only file "*_pythonfmu.so" of `folder`, or NULL.  malloc'd. */
static char *single_real_library(const char *folder)
{
    DIR *dir = opendir(folder);
    if (dir == NULL)
        return NULL;
    char *found = NULL;
    int count = 0;
    const char *suffix = TC_SHIM_REAL_SUFFIX ".so";
    size_t ns = strlen(suffix);
    struct dirent *entry;
    while ((entry = readdir(dir)) != NULL) {
        size_t n = strlen(entry->d_name);
        if (n > ns && strcmp(entry->d_name + n - ns, suffix) == 0 && ++count == 1) {
            found = malloc(strlen(folder) + n + 2);
            if (found != NULL)
                sprintf(found, "%s/%s", folder, entry->d_name);
        }
    }
    closedir(dir);
    if (count != 1) {
        free(found);
        return NULL;
    }
    return found;
}

static const char shim_anchor = 0; /* an address inside this library, for dladdr */

/* The real library's path: <this file's stem>_pythonfmu.so next to this file, else the
 * only *_pythonfmu.so next to it or in <resources>/../binaries/linux64.  malloc'd. */
static char *real_library_path(const char *resources)
{
    Dl_info info;
    char self[PATH_MAX];
    if (dladdr(&shim_anchor, &info) == 0 || info.dli_fname == NULL)
        return NULL;
    if (realpath(info.dli_fname, self) == NULL)
        snprintf(self, sizeof self, "%s", info.dli_fname);
    char *slash = strrchr(self, '/');
    const char *folder = ".", *file = self;
    if (slash != NULL) {
        *slash = '\0';
        folder = self;
        file = slash + 1;
    }
    size_t stem = strlen(file);
    if (stem > 3 && strcmp(file + stem - 3, ".so") == 0)
        stem -= 3;
    char *path = malloc(strlen(folder) + stem + sizeof TC_SHIM_REAL_SUFFIX ".so" + 2);
    if (path == NULL)
        return NULL;
    sprintf(path, "%s/%.*s%s.so", folder, (int)stem, file, TC_SHIM_REAL_SUFFIX);
    if (access(path, R_OK) == 0)
        return path;
    free(path);
    if ((path = single_real_library(folder)) != NULL)
        return path;
    if (resources != NULL) {
        char binaries[PATH_MAX];
        snprintf(binaries, sizeof binaries, "%s/../binaries/linux64", resources);
        return single_real_library(binaries);
    }
    return NULL;
}

/* Open the real library and look up every function; 0 on success.  Under g_lock. */
static int load_real(const LogTo *to, const char *resources)
{
    if (prepare_python(to, resources) != 0)
        return -1;
    char *path = real_library_path(resources);
    if (path == NULL) {
        shim_log(to->host, to->name, to->logging_on, fmi2Error,
                 SHIM "cannot find the pythonfmu library (<modelIdentifier>%s.so) next to "
                 "the FMU binary", TC_SHIM_REAL_SUFFIX);
        return -1;
    }
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        shim_log(to->host, to->name, to->logging_on, fmi2Error,
                 SHIM "cannot load %s: %s", path, dlerror());
        free(path);
        return -1;
    }
    RealApi api;
    const char *missing = NULL;
#define TC_LOOKUP(name, params, args) \
    if ((*(void **)(&api.name) = dlsym(handle, #name)) == NULL && missing == NULL) \
        missing = #name;
    TC_SHIM_FORWARDED(TC_LOOKUP)
    TC_LOOKUP(fmi2Instantiate, (), ())
    TC_LOOKUP(fmi2FreeInstance, (), ())
    TC_LOOKUP(fmi2SetDebugLogging, (), ())
#undef TC_LOOKUP
    if (missing != NULL) {
        shim_log(to->host, to->name, to->logging_on, fmi2Error,
                 SHIM "%s does not export %s", path, missing);
        dlclose(handle);
        free(path);
        return -1;
    }
    shim_log(to->host, to->name, to->logging_on, fmi2OK, SHIM "forwarding to %s", path);
    free(path);
    g_api = api;
    g_real = handle;
    return 0;
}

__attribute__((destructor)) static void unload_real(void)
{
    if (g_real != NULL)
        dlclose(g_real);
    g_real = NULL;
}

/* -- FMI functions the shim implements -------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

static void free_categories(ShimInstance *s)
{
    for (size_t i = 0; i < s->n_categories; ++i)
        free(s->categories[i]);
    free(s->categories);
    s->categories = NULL;
    s->n_categories = 0;
}

static void free_instance(ShimInstance *s)
{
    free_categories(s);
    s->magic = 0;
    if (s->own_memory || s->host.freeMemory == NULL)
        free(s);
    else
        s->host.freeMemory(s);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (functions == NULL)
        return NULL;
    LogTo to = {functions, instanceName, loggingOn};
    char *resources = uri_to_path(fmuResourceLocation);
    if (resources == NULL) {
        shim_log(functions, instanceName, loggingOn, fmi2Error,
                 SHIM "fmuResourceLocation %s is not a local file URI",
                 fmuResourceLocation != NULL ? fmuResourceLocation : "(NULL)");
        return NULL;
    }
    pthread_mutex_lock(&g_lock);
    int loaded = g_real != NULL || load_real(&to, resources) == 0;
    pthread_mutex_unlock(&g_lock);
    char *uri = loaded ? path_to_uri(resources) : NULL;
    free(resources);
    if (uri == NULL)
        return NULL;

    ShimInstance *s = functions->allocateMemory != NULL
                          ? functions->allocateMemory(1, sizeof *s) : NULL;
    int own_memory = s == NULL;
    if (own_memory)
        s = calloc(1, sizeof *s);
    if (s == NULL) {
        free(uri);
        shim_log(functions, instanceName, loggingOn, fmi2Error, SHIM "out of memory");
        return NULL;
    }
    memset(s, 0, sizeof *s);
    s->magic = SHIM_MAGIC;
    s->own_memory = own_memory;
    s->host = *functions;
    s->inner.logger = shim_logger;
    s->inner.allocateMemory = functions->allocateMemory;
    s->inner.freeMemory = functions->freeMemory;
    s->inner.stepFinished = NULL; /* pythonfmu never runs asynchronously */
    s->inner.componentEnvironment = s;
    s->logging_on = loggingOn;
    s->worst = fmi2OK;
    s->real = g_api.fmi2Instantiate(instanceName, fmuType, fmuGUID, uri, &s->inner, visible,
                                    fmi2True);
    free(uri);
    if (s->real == NULL) {
        shim_log(functions, instanceName, loggingOn, fmi2Error,
                 SHIM "the pythonfmu library returned NULL from fmi2Instantiate (see the "
                 "messages before this one)");
        free_instance(s);
        return NULL;
    }
    return s;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    ShimInstance *s = instance(c);
    if (s == NULL)
        return;
    s->worst = fmi2OK;
    g_api.fmi2FreeInstance(s->real);
    free_instance(s);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    ShimInstance *s = instance(c);
    if (s == NULL)
        return fmi2Error;
    free_categories(s);
    if (nCategories > 0 && categories != NULL) {
        s->categories = calloc(nCategories, sizeof *s->categories);
        if (s->categories == NULL)
            return fmi2Error;
        for (size_t i = 0; i < nCategories; ++i) {
            if (categories[i] == NULL)
                continue;
            if ((s->categories[s->n_categories] = strdup(categories[i])) == NULL)
                return fmi2Error;
            s->n_categories++;
        }
    }
    s->logging_on = loggingOn;
    s->worst = fmi2OK;
    fmi2Status status = g_api.fmi2SetDebugLogging(s->real, fmi2True, 0, NULL);
    return combine(status, s->worst);
}

/* -- every other function: forwarded ----------------------------------------------------- */
#define TC_FORWARD(name, params, args) \
    EXPORT fmi2Status name params \
    { \
        ShimInstance *s = instance(c); \
        if (s == NULL) \
            return fmi2Error; \
        s->worst = fmi2OK; \
        fmi2Status status = g_api.name args; \
        return combine(status, s->worst); \
    }
TC_SHIM_FORWARDED(TC_FORWARD)
#undef TC_FORWARD
