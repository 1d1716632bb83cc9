// SPDX-License-Identifier: Apache-2.0
// Shared helpers of the bindings: numpy arrays as views (no copy), results as numpy arrays
// that own their C++ buffer, and progress callbacks that can cancel.
#pragma once

#include <pybind11/functional.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <string>
#include <vector>

#include "vitrail/model/image.h"
#include "vitrail/model/error.h"
#include "vitrail/model/ltm.h"
#include "vitrail/model/parallel.h"
#include "vitrail/recovery/sparse.h"

namespace vitrail {
class ColorConfig;
}

namespace vitrail::python {

namespace py = pybind11;
using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

inline std::string shapeOf(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

/// Converts anything array-like to a C-contiguous float32 array, naming `what` on failure.
inline FloatArray asFloatArray(const py::handle& obj, const char* what) {
  if (py::isinstance<py::array>(obj)) {
    const auto kind = py::reinterpret_borrow<py::array>(obj).dtype().kind();
    if (kind != 'f' && kind != 'i' && kind != 'u' && kind != 'b')
      throw py::type_error(std::string(what) + ": expected a real-valued array, got dtype " +
                           std::string(py::str(py::reinterpret_borrow<py::array>(obj).dtype())));
  }
  auto arr = FloatArray::ensure(obj);
  if (!arr) throw py::type_error(std::string(what) + ": expected an array of float32 (or convertible)");
  return arr;
}

/// `(P, H, W, C)` view of a stack.
inline ConstStackView stackView(const FloatArray& a, const char* what) {
  if (a.ndim() != 4)
    throw py::value_error(std::string(what) + ": expected shape (P, H, W, C), got " + shapeOf(a));
  return {a.data(), int(a.shape(0)), int(a.shape(1)), int(a.shape(2)), int(a.shape(3))};
}

/// `(H, W, C)` view of an image; `(H, W)` is taken as one channel.
inline ConstImageView imageView(const FloatArray& a, const char* what) {
  if (a.ndim() == 2) return {a.data(), int(a.shape(0)), int(a.shape(1)), 1};
  if (a.ndim() != 3) throw py::value_error(std::string(what) + ": expected shape (H, W, C), got " + shapeOf(a));
  return {a.data(), int(a.shape(0)), int(a.shape(1)), int(a.shape(2))};
}

/// A numpy array that takes ownership of a std::vector<float> (no copy).
inline py::array_t<float> ownArray(std::vector<float>&& data, std::vector<py::ssize_t> shape) {
  auto* holder = new std::vector<float>(std::move(data));
  py::capsule owner(holder, [](void* p) { delete static_cast<std::vector<float>*>(p); });
  return py::array_t<float>(shape, holder->data(), owner);
}

inline py::array_t<float> toArray(Image&& img) {
  const std::vector<py::ssize_t> shape{img.height(), img.width(), img.channels()};
  return ownArray(std::move(img.pixels()), shape);
}

inline py::array_t<float> toArray(ImageStack&& st) {
  const std::vector<py::ssize_t> shape{st.count(), st.height(), st.width(), st.channels()};
  return ownArray(std::move(st.pixels()), shape);
}

/// Metadata (provenance) as a Python dict of int / float / str.
inline py::dict metadataDict(const Metadata& md) {
  py::dict d;
  for (const auto& [k, v] : md) std::visit([&](const auto& x) { d[py::str(k)] = x; }, v);
  return d;
}

/// Wraps an optional Python callable `progress(fraction) -> bool | None` as a Progress.
/// Returning False, raising, or Ctrl-C cancels the job; the Python error is re-raised after.
class PyProgress {
 public:
  explicit PyProgress(py::object cb) : cb_(std::move(cb)) {}
  Progress get() {
    if (cb_.is_none()) {
      // Still honour Ctrl-C on long jobs.
      return [this](double) {
        py::gil_scoped_acquire gil;
        if (PyErr_CheckSignals() != 0) {
          error_ = std::make_shared<py::error_already_set>();
          return false;
        }
        return true;
      };
    }
    return [this](double f) {
      py::gil_scoped_acquire gil;
      try {
        py::object r = cb_(f);
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
        return r.is_none() || r.cast<bool>();
      } catch (py::error_already_set& e) {
        error_ = std::make_shared<py::error_already_set>(std::move(e));
        return false;
      }
    };
  }
  /// Re-raises the callback's Python error, if any (call with the GIL held).
  void rethrow() {
    if (error_) {
      auto e = error_;
      error_.reset();
      throw std::move(*e);
    }
  }

 private:
  py::object cb_;
  std::shared_ptr<py::error_already_set> error_;
};

/// Runs `work` with the GIL released and the callback's Python error, if any, re-raised after
/// — whether the job was cancelled by it or finished with an error on its last report.
template <class Work>
auto runWithProgress(PyProgress& cb, Work&& work) {
  using Result = decltype(work());
  Result out;
  try {
    py::gil_scoped_release release;
    out = work();
  } catch (const Cancelled&) {
    cb.rethrow();
    throw;
  }
  cb.rethrow();
  return out;
}

/// Sets `opt`'s mu rule from the Python `mu` argument of recover_sparse / recover_tiled: "auto",
/// None / "unbounded" / inf, a number (fixed), or an (H_c, W_c, C) map. Errors start with `who`.
void parseMu(const py::object& mu, SparseRecoveryOptions& opt, const char* who);
/// `weight_bits`: "auto" (kAutoWeightBits) or an int in [0, 23]. Errors start with `who`.
int parseWeightBits(const py::object& bits, const char* who);
/// `saturation` of every recovery: "auto" (kAutoSaturation), None (+inf: none) or a positive
/// level. Errors start with `who`.
double parseSaturation(const py::object& saturation, const char* who);
/// Sets `opt.shiftMode` from "auto", "average" or "joint". Errors start with `who`.
void parseShiftMode(const std::string& mode, SparseRecoveryOptions& opt, const char* who);

/// The value a library name parser (`shiftModeFromName`, ...) gives `name`: the names live beside
/// their enums in C++; the InvalidArgument naming the choices becomes a ValueError that starts
/// with `who`, the function refusing it.
template <class E>
E fromName(E (*parse)(const std::string&), const std::string& name, const char* who) {
  try {
    return parse(name);
  } catch (const InvalidArgument& e) {
    throw py::value_error(std::string(who) + ": " + e.what());
  }
}

/// A path argument (str or os.PathLike) as the library takes it.
inline std::string fsPath(const py::handle& path) {
  return py::module_::import("os").attr("fspath")(path).cast<std::string>();
}

/// A `config` argument: a vitrail.ColorConfig, or None for the config in effect
/// (ColorConfig::current()). Defined in color/color.cpp.
ColorConfig colorConfigArg(const py::object& config);

// The bind functions main.cpp joins, one per library header: bind<Part><Header> in
// libvitrail/python/<part>/<header>.cpp binds libvitrail/include/vitrail/<part>/<header>.h.
void bindColorColor(py::module_& m);
void bindIoDictionaryFile(py::module_& m);
void bindIoHdrMerge(py::module_& m);
void bindIoImageIo(py::module_& m);
void bindIoImageStack(py::module_& m);
void bindIoLtmFile(py::module_& m);
void bindIoManifest(py::module_& m);
void bindLearningDictionary(py::module_& m);
void bindLearningLearn(py::module_& m);
void bindLearningTrainingSet(py::module_& m);
void bindMetricsCompactness(py::module_& m);
void bindMetricsMetrics(py::module_& m);
void bindModelGeometry(py::module_& m);
void bindModelLtm(py::module_& m);
void bindStackSource(py::module_& m);  // model/stack_source.cpp
void bindRecoveryBanded(py::module_& m);
void bindRecoveryBaselines(py::module_& m);
void bindRecoveryCodePruning(py::module_& m);
void bindRecoveryScreening(py::module_& m);
void bindRecoverySparse(py::module_& m);
void bindRecoveryTiled(py::module_& m);
void bindRelightLod(py::module_& m);
void bindRelightPrepared(py::module_& m);
void bindRelightRelight(py::module_& m);
void bindSimulateGlass(py::module_& m);
void bindSimulateNoise(py::module_& m);
void bindSimulatePatterns(py::module_& m);
void bindSimulateSky(py::module_& m);
void bindSolversHomotopy(py::module_& m);
void bindSolversL1Ball(py::module_& m);
void bindSolversNnls(py::module_& m);
void bindTiersTiers(py::module_& m);

}  // namespace vitrail::python
