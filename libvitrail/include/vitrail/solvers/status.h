// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Outcome of a numerical solve, shared by every solver (Eigen's `ComputationInfo`).
#pragma once

namespace vitrail {

/// What a solver's `solve()` achieved. Numerical failure is a status, never an exception.
enum class SolverInfo {
  Success,         ///< converged to the stated tolerance
  NumericalIssue,  ///< a factorisation broke down (singular or non-finite data); result is the best feasible point
  NoConvergence,   ///< iteration limit reached; result is feasible but not optimal to tolerance
  InvalidInput,    ///< non-finite input; result set to zero
};

inline const char* toString(SolverInfo info) {
  switch (info) {
    case SolverInfo::Success: return "success";
    case SolverInfo::NumericalIssue: return "numerical-issue";
    case SolverInfo::NoConvergence: return "no-convergence";
    case SolverInfo::InvalidInput: return "invalid-input";
  }
  return "unknown";
}

}  // namespace vitrail
