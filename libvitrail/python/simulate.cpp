// SPDX-License-Identifier: Apache-2.0
// Bindings of the simulation part (procedural glass, illumination ensembles, noise).
#include "common.h"

namespace vitrail::python {

void bindSimulate(py::module_& m) {
  (void)m;  // filled in by the simulation part
}

}  // namespace vitrail::python
