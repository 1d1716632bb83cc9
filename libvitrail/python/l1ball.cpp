// SPDX-License-Identifier: Apache-2.0
// Bindings of the l1-ball constrained non-negative solver of eq. (10).
#include "common.h"

namespace vitrail::python {

void bindL1Ball(py::module_& m) {
  (void)m;  // filled in by the sparse-solver part
}

}  // namespace vitrail::python
