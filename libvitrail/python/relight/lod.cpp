// SPDX-License-Identifier: Apache-2.0
// Bindings of relight/lod.h: the LOD pyramid (coarsen, pool_light, choose_level, LodPyramid,
// lod_pyramid) and Ltm.coarsen / Ltm.level (the class is bound by model/ltm.cpp).
#include <optional>

#include "../common.h"
#include "vitrail/relight/lod.h"

namespace vitrail::python {

void bindRelightLod(py::module_& m) {
  m.def("coarsen", [](const Ltm& t, int threads) { py::gil_scoped_release r; return coarsen(t, threads); },
        py::arg("ltm"), py::arg("threads") = 0,
        "One LOD level coarser: 2x2 camera means, 2x2 light blocks summed (mass kept); banded.");
  m.def("pool_light", [](py::object light, int level) {
        FloatArray a = asFloatArray(light, "pool_light: light");
        ConstImageView v = imageView(a, "pool_light: light");
        Image out;
        {
          py::gil_scoped_release r;
          out = poolLight(v, level);
        }
        return toArray(std::move(out));
      },
      py::arg("light"), py::arg("level"), "The light for LOD level `level`: level times 2x2 block means.");
  m.def("choose_level", [](double footprint, int levels, std::optional<int> override, double bias) {
        return chooseLevel(footprint, levels, override ? *override : -1, bias);
      },
      py::arg("footprint"), py::arg("levels"), py::arg("override") = py::none(), py::arg("bias") = 0.0,
      "LOD level for a window whose footprint is `footprint` screen pixels per LTM camera pixel (one axis): "
      "floor(log2(1/footprint) + bias) clamped to [0, levels-1]; `override` picks a level instead.");

  py::class_<LodPyramid>(m, "LodPyramid", "Levels 0 (the LTM) to L-1 of an LTM, each pooled 2x2 from the one below.")
      .def_property_readonly("levels", &LodPyramid::levels)
      .def("__len__", &LodPyramid::levels)
      .def("level", &LodPyramid::level, py::arg("k"), py::return_value_policy::reference_internal)
      .def("__getitem__", [](const LodPyramid& p, int k) -> const Ltm& {
        if (k < 0) k += p.levels();
        if (k < 0 || k >= p.levels()) throw py::index_error("LodPyramid: level out of range");
        return p.level(k);
      }, py::return_value_policy::reference_internal)
      .def("choose_level", [](const LodPyramid& p, double footprint, std::optional<int> override, double bias) {
        return p.chooseLevel(footprint, override ? *override : -1, bias);
      }, py::arg("footprint"), py::arg("override") = py::none(), py::arg("bias") = 0.0)
      .def("relight", [](const LodPyramid& p, py::object light, int k, int threads) {
        FloatArray a = asFloatArray(light, "LodPyramid.relight: light");
        ConstImageView v = imageView(a, "LodPyramid.relight: light");
        Image out;
        {
          py::gil_scoped_release r;
          out = p.relight(v, k, threads);
        }
        return toArray(std::move(out));
      }, py::arg("light"), py::arg("level"), py::arg("threads") = 0,
         "Relights level k; the light is at level 0's size (pooled here) or at level k's.")
      .def_property_readonly("nbytes", &LodPyramid::bytes)
      .def("__repr__", [](const LodPyramid& p) {
        std::string s = "LodPyramid(" + std::to_string(p.levels()) + " levels:";
        for (int k = 0; k < p.levels(); ++k) {
          const auto& g = p.level(k).geometry();
          s += " " + std::to_string(g.camera().width) + "x" + std::to_string(g.camera().height) + "/w" +
               std::to_string(g.window());
        }
        return s + ")";
      });
  m.def("lod_pyramid", [](const Ltm& t, int levels, int threads, py::object progress) {
        LodOptions o;
        o.levels = levels;
        o.threads = threads;
        PyProgress cb(progress);
        o.progress = cb.get();
        return runWithProgress(cb, [&] { return LodPyramid::build(t, o); });
      },
      py::arg("ltm"), py::arg("levels") = LodOptions{}.levels, py::arg("threads") = LodOptions{}.threads,
      py::arg("progress") = py::none(),
      "Builds the LOD pyramid of an LTM (levels = 0: until the camera's shorter side is below 16 px or the "
      "light's below 4).");

  // Ltm methods (the class is bound by bindModel).
  auto ltm = py::reinterpret_borrow<py::class_<Ltm>>(m.attr("Ltm"));
  ltm.def("coarsen", [](const Ltm& t, int threads) { py::gil_scoped_release r; return coarsen(t, threads); },
          py::arg("threads") = 0, "One LOD level coarser (see vitrail.coarsen).");
  ltm.def("level", [](const Ltm& t, int k, int threads) { py::gil_scoped_release r; return lodLevel(t, k, threads); },
      py::arg("k"), py::arg("threads") = 0, "LOD level k of this LTM (k 2x2 poolings; level 0 is a copy).");
}

}  // namespace vitrail::python
