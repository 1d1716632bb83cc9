// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The one error hierarchy of libvitrail.
///
/// Rules shared by the whole library:
///  - Bad arguments (shapes, sizes, values, indices) throw `vitrail::InvalidArgument`
///    (a `std::invalid_argument`) or `vitrail::OutOfRange` (a `std::out_of_range`) whose
///    message names the argument, what was expected and what was given.
///  - Files that cannot be read or written throw `vitrail::IoError`; files that are read
///    but inconsistent throw `vitrail::FormatError`.
///  - Numerical outcomes (no convergence, ill-conditioning, under-determination) are not
///    exceptions: they are statuses and flags reported with the result.
/// Python maps InvalidArgument to ValueError, OutOfRange to IndexError, IoError to
/// OSError and the rest to vitrail.Error.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>

namespace vitrail {

/// Base of the errors libvitrail raises on purpose (not a `std::bad_alloc`).
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// An argument has the wrong shape, size or value.
class InvalidArgument : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

/// An index (pixel, channel, frame, atom) lies outside its range.
class OutOfRange : public std::out_of_range {
 public:
  using std::out_of_range::out_of_range;
};

/// A file or stream could not be opened, read or written.
class IoError : public Error {
 public:
  using Error::Error;
};

/// A file was read but its content is malformed, truncated or inconsistent.
class FormatError : public Error {
 public:
  using Error::Error;
};

/// The job was cancelled by the caller (progress callback returned false).
class Cancelled : public Error {
 public:
  using Error::Error;
};

namespace detail {
template <class... Args>
std::string concat(Args&&... args) {
  std::ostringstream os;
  (os << ... << std::forward<Args>(args));
  return os.str();
}
}  // namespace detail

/// Throws InvalidArgument with the streamed message unless `cond` holds.
template <class... Args>
inline void require(bool cond, Args&&... message) {
  if (!cond) throw InvalidArgument(detail::concat(std::forward<Args>(message)...));
}

}  // namespace vitrail
