/* The source hash the library was built from (setup.py passes AD_SOURCE_HASH). */
#include "native.h"

#ifndef AD_SOURCE_HASH
#define AD_SOURCE_HASH "unknown"
#endif

const char *ad_source_hash(void) { return AD_SOURCE_HASH; }
