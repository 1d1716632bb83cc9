// SPDX-License-Identifier: Apache-2.0
// The private extension module `vitrail._vitrail`. libvitrail/python/<part>/<header>.cpp binds
// libvitrail/include/vitrail/<part>/<header>.h (common.h declares each bind function); this file
// joins them and maps the library's errors to Python exceptions once.
#include "common.h"
#include "vitrail/model/error.h"
#include "vitrail/version.h"

namespace py = pybind11;
using namespace vitrail;

#ifndef VITRAIL_MODULE_NAME
#define VITRAIL_MODULE_NAME _vitrail
#endif

PYBIND11_MODULE(VITRAIL_MODULE_NAME, m) {
  m.doc() = "VITRAIL native core: banded light transport of stained glass (see the vitrail package)";
  m.attr("__version__") = vitrail::version();

  // Translators are tried last-registered first: base before refinements.
  static py::exception<Error> error(m, "Error", PyExc_RuntimeError);
  static py::exception<FormatError> formatError(m, "FormatError", error.ptr());
  static py::exception<Cancelled> cancelled(m, "Cancelled", error.ptr());
  static py::exception<IoError> ioError(m, "IoError", PyExc_OSError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const IoError& e) {
      PyErr_SetString(ioError.ptr(), e.what());
    } catch (const FormatError& e) {
      PyErr_SetString(formatError.ptr(), e.what());
    } catch (const Cancelled& e) {
      PyErr_SetString(cancelled.ptr(), e.what());
    } catch (const Error& e) {
      PyErr_SetString(error.ptr(), e.what());
    }
  });

  // The order is visible: a signature names a class as Python knows it only if the class is
  // bound by then (else by its C++ name), and the bindings that add methods to Ltm or
  // Dictionary, or subclass StackSource, need those classes bound first.
  python::bindModelGeometry(m);
  python::bindModelLtm(m);
  python::bindRelightRelight(m);  // adds Ltm.relight, Ltm.relight_stack
  python::bindRecoveryCodePruning(m);
  python::bindRecoveryBanded(m);
  python::bindRecoverySparse(m);  // names Dictionary before it is bound: kept, its docstring says vitrail::Dictionary
  python::bindSimulateGlass(m);
  python::bindSimulatePatterns(m);
  python::bindSimulateNoise(m);
  python::bindMetricsMetrics(m);
  python::bindSolversNnls(m);
  python::bindSolversL1Ball(m);
  python::bindLearningDictionary(m);
  python::bindLearningTrainingSet(m);
  python::bindLearningLearn(m);  // adds Dictionary.encode
  python::bindSolversHomotopy(m);
  python::bindColorColor(m);
  python::bindIoLtmFile(m);  // adds Ltm.save
  python::bindIoDictionaryFile(m);
  python::bindStackSource(m);
  python::bindRecoveryTiled(m);
  python::bindRelightPrepared(m);  // adds Ltm.prepare
  python::bindTiersTiers(m);
  python::bindRelightLod(m);  // adds Ltm.coarsen, Ltm.level
  python::bindRecoveryBaselines(m);
  python::bindMetricsCompactness(m);
  python::bindSimulateSky(m);
  python::bindRecoveryScreening(m);
  python::bindIoImageIo(m);
  python::bindIoHdrMerge(m);
  python::bindIoImageStack(m);  // FileStackSource, a StackSource
  python::bindIoManifest(m);
}
