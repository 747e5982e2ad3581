// A minimal assertion harness for the ctest executables (no external test framework offline).
#pragma once

#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace avio_test {
inline int& failures() {
  static int n = 0;
  return n;
}
}  // namespace avio_test

#define AVIO_CHECK(cond)                                                      \
  do {                                                                        \
    if (!(cond)) {                                                            \
      std::fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond); \
      ++avio_test::failures();                                                \
    }                                                                         \
  } while (0)

#define AVIO_CHECK_NEAR(a, b, tol)                                                           \
  do {                                                                                       \
    const double avio_a_ = (a), avio_b_ = (b);                                               \
    if (!(std::fabs(avio_a_ - avio_b_) <= (tol))) {                                          \
      std::fprintf(stderr, "%s:%d: |%s - %s| = |%.12g - %.12g| > %g\n", __FILE__, __LINE__, #a, \
                   #b, avio_a_, avio_b_, (double)(tol));                                     \
      ++avio_test::failures();                                                               \
    }                                                                                        \
  } while (0)

// `stmt` must throw an `exc`; anything else (no throw, another type) counts as a failure.
#define AVIO_CHECK_THROWS(stmt, exc)                                                  \
  do {                                                                               \
    bool avio_thrown_ = false;                                                       \
    try {                                                                            \
      stmt;                                                                          \
    } catch (const exc&) {                                                           \
      avio_thrown_ = true;                                                           \
    }                                                                                \
    if (!avio_thrown_) {                                                             \
      std::fprintf(stderr, "%s:%d: %s did not throw %s\n", __FILE__, __LINE__, #stmt, #exc); \
      ++avio_test::failures();                                                       \
    }                                                                                \
  } while (0)

#define AVIO_TEST_MAIN_END()                                          \
  do {                                                                \
    if (avio_test::failures()) {                                      \
      std::fprintf(stderr, "%d check(s) failed\n", avio_test::failures()); \
      return EXIT_FAILURE;                                            \
    }                                                                 \
    std::printf("all checks passed\n");                               \
    return EXIT_SUCCESS;                                              \
  } while (0)
