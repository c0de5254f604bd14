/* aerodamage's compiled kernels: shared declarations (kernels/_native/__init__.py loads the
 * library with ctypes; no Python C API is used, so one build serves any CPython of the platform).
 *
 * Conventions: every array is C-contiguous float64 (row-major) unless named otherwise;
 * sizes are int64; booleans are uint8 (0/1). A kernel never allocates memory the caller
 * must free and never keeps a pointer beyond its return.
 */
#ifndef AERODAMAGE_NATIVE_H
#define AERODAMAGE_NATIVE_H

#include <stdint.h>

#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
/* one clone for AVX2 + FMA machines (x86-64-v3), one for any x86-64; picked at load time */
#define AD_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define AD_CLONES
#endif

#define AD_EXPORT __attribute__((visibility("default")))

/* the hash of the C sources this library was built from (setup.py), checked by the loader */
AD_EXPORT const char *ad_source_hash(void);

#endif
