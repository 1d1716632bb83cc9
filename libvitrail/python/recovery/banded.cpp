// SPDX-License-Identifier: Apache-2.0
// Bindings of recovery/banded.h: recover_banded, the controlled one-off recovery of eq. (7).
#include "../common.h"

#include <limits>

#include "vitrail/recovery/banded.h"

namespace vitrail::python {

double parseSaturation(const py::object& saturation, const char* who) {
  if (saturation.is_none()) return std::numeric_limits<double>::infinity();
  if (py::isinstance<py::str>(saturation)) {
    if (saturation.cast<std::string>() == "auto") return kAutoSaturation;
  } else if (py::isinstance<py::float_>(saturation) || py::isinstance<py::int_>(saturation)) {
    const double level = saturation.cast<double>();
    if (level > 0) return level;  // NaN and <= 0 fall through
  }
  throw py::value_error(std::string(who) + ": saturation must be 'auto', None (no level) or a positive level, got " +
                        std::string(py::repr(saturation)));
}

void bindRecoveryBanded(py::module_& m) {
  m.def("recover_banded", [](py::object Y, py::object L, const BandGeometry& g, int threads, double tolerance,
                             bool warmStart, py::object saturation, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_banded: Y"), la = asFloatArray(L, "recover_banded: L");
        ConstStackView yv = stackView(ya, "recover_banded: Y (observations)");
        ConstStackView lv = stackView(la, "recover_banded: L (illuminations)");
        PyProgress cb(progress);
        BandedRecoveryOptions opt;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        opt.saturation = parseSaturation(saturation, "recover_banded");
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverBanded(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("threads") = BandedRecoveryOptions{}.threads,
      py::arg("tolerance") = BandedRecoveryOptions{}.tolerance, py::arg("warm_start") = BandedRecoveryOptions{}.warmStart,
      py::arg("saturation") = "auto", py::arg("progress") = py::none(),
      R"doc(Controlled one-off recovery, eq. (7): per pixel and channel, exact non-negative least squares
over its window. Y is (P, H_c, W_c, C), L is (P, H_l, W_l, C) or (P, H_l, W_l, 1). Returns an Ltm whose
metadata reports under-determination (P <= nu), ill-conditioned windows, solver outcomes and warnings.
saturation: 'auto' (the stack's maximum when at least 0.1% of the values equal it: a clip), None
(use every finite value) or a level; observations at or above it are left out of their pixel's fit
(metadata saturated_observations, saturation_level).)doc");
}

}  // namespace vitrail::python
