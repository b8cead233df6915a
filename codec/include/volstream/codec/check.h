// VS_CHECK / VS_DCHECK: assertions for programming errors (never for bad input,
// which gets an Errc instead). Always-on checks print their operands and abort,
// in the manner of pbrt-v4's src/pbrt/util/check.h.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>

namespace volstream::detail {

[[noreturn]] inline void checkFailed(const char* file, int line, const char* expr,
                                     const std::string& operands) {
  std::fprintf(stderr, "%s:%d: VS_CHECK failed: %s%s%s\n", file, line, expr,
               operands.empty() ? "" : " with ", operands.c_str());
  std::fflush(stderr);
  std::abort();
}

template <typename A, typename B>
std::string formatOperands(const A& a, const B& b) {
  std::ostringstream s;
  s << "lhs = " << a << ", rhs = " << b;
  return s.str();
}

}  // namespace volstream::detail

#define VS_CHECK(cond)                                                                   \
  do {                                                                                   \
    if (!(cond)) [[unlikely]]                                                            \
      ::volstream::detail::checkFailed(__FILE__, __LINE__, #cond, std::string());        \
  } while (0)

#define VS_CHECK_OP(a, op, b)                                                              \
  do {                                                                                     \
    const auto& vsA_ = (a);                                                                \
    const auto& vsB_ = (b);                                                                \
    if (!(vsA_ op vsB_)) [[unlikely]]                                                      \
      ::volstream::detail::checkFailed(__FILE__, __LINE__, #a " " #op " " #b,              \
                                       ::volstream::detail::formatOperands(vsA_, vsB_)); \
  } while (0)

#define VS_CHECK_EQ(a, b) VS_CHECK_OP(a, ==, b)
#define VS_CHECK_NE(a, b) VS_CHECK_OP(a, !=, b)
#define VS_CHECK_LT(a, b) VS_CHECK_OP(a, <, b)
#define VS_CHECK_LE(a, b) VS_CHECK_OP(a, <=, b)
#define VS_CHECK_GT(a, b) VS_CHECK_OP(a, >, b)
#define VS_CHECK_GE(a, b) VS_CHECK_OP(a, >=, b)

#ifndef NDEBUG
#define VS_DCHECK(cond) VS_CHECK(cond)
#else
#define VS_DCHECK(cond) \
  do {                  \
  } while (false && (cond))
#endif
