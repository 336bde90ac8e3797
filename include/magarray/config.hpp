// magarray version macros and the configurable assertion hook.
#pragma once

#define MAGARRAY_VERSION_MAJOR 0
#define MAGARRAY_VERSION_MINOR 1
#define MAGARRAY_VERSION_PATCH 0
#define MAGARRAY_VERSION_STRING "0.1.0"
// One integer that grows with every release: major * 10000 + minor * 100 + patch.
#define MAGARRAY_VERSION \
  (MAGARRAY_VERSION_MAJOR * 10000 + MAGARRAY_VERSION_MINOR * 100 + MAGARRAY_VERSION_PATCH)

// MAGARRAY_ASSERT checks programming errors (broken preconditions), never bad
// data: bad data is reported through magarray::Status or an empty optional.
// Define MAGARRAY_ASSERT before including any magarray header to route it to
// your own handler (e.g. a firmware fault hook); by default it is assert().
#ifndef MAGARRAY_ASSERT
#include <cassert>
#define MAGARRAY_ASSERT(cond) assert(cond)
#endif

/// Inlining of a hot-path helper that the compiler's size heuristics would otherwise call
/// out of line (measured: the U-D update out of line costs the AKF's add() about 7%).
#if defined(__GNUC__) || defined(__clang__)
#define MAGARRAY_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define MAGARRAY_ALWAYS_INLINE inline
#endif
