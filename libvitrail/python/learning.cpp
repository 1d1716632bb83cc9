// SPDX-License-Identifier: Apache-2.0
// Bindings of dictionary learning (Algorithm 1) and the Dictionary type.
#include "common.h"

namespace vitrail::python {

void bindLearning(py::module_& m) {
  (void)m;  // filled in by the dictionary-learning part
}

}  // namespace vitrail::python
