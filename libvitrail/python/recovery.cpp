// SPDX-License-Identifier: Apache-2.0
// Bindings of the recoveries (eq. 7 here; the sparse ones join as they land).
#include "common.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/sparse.h"

#include <cmath>

namespace vitrail::python {

void bindRecovery(py::module_& m) {
  m.def("recover_banded", [](py::object Y, py::object L, const BandGeometry& g, int threads, double tolerance,
                             bool warmStart, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_banded: Y"), la = asFloatArray(L, "recover_banded: L");
        ConstStackView yv = stackView(ya, "recover_banded: Y (observations)");
        ConstStackView lv = stackView(la, "recover_banded: L (illuminations)");
        PyProgress cb(progress);
        BandedRecoveryOptions opt;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverBanded(yv, lv, g, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::kw_only(), py::arg("threads") = 0,
      py::arg("tolerance") = 1e-10, py::arg("warm_start") = true, py::arg("progress") = py::none(),
      R"doc(Controlled one-off recovery, eq. (7): per pixel and channel, exact non-negative least squares
over its window. Y is (P, H_c, W_c, C), L is (P, H_l, W_l, C) or (P, H_l, W_l, 1). Returns an Ltm whose
metadata reports under-determination (P <= nu), solver outcomes and warnings.)doc");

  m.def("recover_sparse", [](py::object Y, py::object L, const BandGeometry& g, const Dictionary& dict,
                             py::object mu, int shift, const std::string& shiftMode, bool coupled, double muScale,
                             int threads, double tolerance, bool warmStart, py::object progress) {
        FloatArray ya = asFloatArray(Y, "recover_sparse: Y"), la = asFloatArray(L, "recover_sparse: L");
        ConstStackView yv = stackView(ya, "recover_sparse: Y (observations)");
        ConstStackView lv = stackView(la, "recover_sparse: L (illuminations)");
        SparseRecoveryOptions opt;
        if (mu.is_none()) {
          opt.muRule = MuRule::Unbounded;
        } else if (py::isinstance<py::str>(mu)) {
          const std::string rule = mu.cast<std::string>();
          if (rule == "auto") opt.muRule = MuRule::Auto;
          else if (rule == "unbounded" || rule == "inf") opt.muRule = MuRule::Unbounded;
          else throw py::value_error("recover_sparse: mu must be 'auto', 'unbounded', a number or an (H_c, W_c, C) array; got '" + rule + "'");
        } else if (py::isinstance<py::float_>(mu) || py::isinstance<py::int_>(mu)) {
          const double v = mu.cast<double>();
          if (std::isinf(v) && v > 0) opt.muRule = MuRule::Unbounded;
          else opt.muRule = MuRule::Fixed, opt.mu = v;
        } else {
          FloatArray ma = asFloatArray(mu, "recover_sparse: mu");
          ConstImageView mv = imageView(ma, "recover_sparse: mu");
          opt.muRule = MuRule::PerPixel;
          opt.muMap = Image(mv.height, mv.width, mv.channels);
          std::copy(mv.data, mv.data + mv.count(), opt.muMap.data());
        }
        if (shiftMode == "auto") opt.shiftMode = ShiftMode::Auto;
        else if (shiftMode == "average") opt.shiftMode = ShiftMode::Average;
        else if (shiftMode == "joint") opt.shiftMode = ShiftMode::Joint;
        else throw py::value_error("recover_sparse: shift_mode must be 'auto', 'average' or 'joint', got '" + shiftMode + "'");
        opt.shift = shift;
        opt.coupled = coupled;
        opt.muScale = muScale;
        opt.threads = threads;
        opt.tolerance = tolerance;
        opt.warmStart = warmStart;
        PyProgress cb(progress);
        opt.progress = cb.get();
        return runWithProgress(cb, [&] { return recoverSparse(yv, lv, g, dict, opt); });
      },
      py::arg("Y"), py::arg("L"), py::arg("geometry"), py::arg("dictionary"), py::arg("mu") = "auto",
      py::arg("shift") = 0, py::kw_only(), py::arg("shift_mode") = "auto", py::arg("coupled") = false,
      py::arg("mu_scale") = 1.0, py::arg("threads") = 0, py::arg("tolerance") = 1e-8, py::arg("warm_start") = true,
      py::arg("progress") = py::none(),
      R"doc(Sparse recovery in a material dictionary, eqs. (10)-(12); returns a coded Ltm.

mu: 'auto' (uncapped fit; outlier masses above mu_scale x the 99th percentile capped), a number, an
(H_c, W_c, C) array, or 'unbounded'/None. shift: delta of eq. (11) (translations in
[-delta, delta]^2), combined by 'average' (the Appendix) or 'joint' (one solve over all
translated atoms); 'auto' takes joint when P > support^2 (the dictionary's), else the centre window only. coupled: eq. (12), three codes per output channel over the RGB window.)doc");
}

}  // namespace vitrail::python
