// SPDX-License-Identifier: Apache-2.0
// Bindings of relighting as a free function (Ltm.relight is the method form).
#include "common.h"
#include "vitrail/relight/relight.h"

namespace vitrail::python {

void bindRelight(py::module_& m) {
  m.def("relight", [](const Ltm& t, py::object light, int threads) {
        FloatArray a = asFloatArray(light, "relight: light");
        ConstImageView v = imageView(a, "relight: light");
        Image out;
        {
          py::gil_scoped_release release;
          out = relight(t, v, threads);
        }
        return toArray(std::move(out));
      },
      py::arg("ltm"), py::arg("light"), py::arg("threads") = 0,
      "y = T l (eq. 1) for a light image (H_l, W_l, C) or (H_l, W_l, 1); returns (H_c, W_c, C).");
}

}  // namespace vitrail::python
