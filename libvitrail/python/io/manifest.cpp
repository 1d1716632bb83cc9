// SPDX-License-Identifier: Apache-2.0
// Bindings of io/manifest.h: capture manifests (Manifest, _load_manifest, _manifest_for_folder;
// the front end is vitrail.capture).
#include "../common.h"
#include "vitrail/color/color.h"
#include "vitrail/io/image_stack.h"
#include "vitrail/io/manifest.h"

namespace vitrail::python {

namespace {

py::dict geometryDict(const ManifestGeometry& g) {
  py::dict d;
  d["camera_size"] = py::make_tuple(g.camera.width, g.camera.height);
  d["light_size"] = py::make_tuple(g.light.width, g.light.height);
  d["window"] = g.window;
  if (g.affine) d["affine"] = std::vector<double>(g.affine->m.begin(), g.affine->m.end());
  if (g.homography) d["homography"] = std::vector<double>(g.homography->m.begin(), g.homography->m.end());
  if (!g.map.empty()) d["map"] = g.map;
  if (!g.pendingCalibration.empty()) d["pending_calibration"] = g.pendingCalibration;
  return d;
}

py::dict sideDict(const ManifestImage& s) {
  py::dict d;
  py::list files;
  for (const auto& f : s.files) {
    py::dict e;
    e["file"] = f.path;
    e["exposure"] = f.exposure ? py::object(py::float_(*f.exposure)) : py::object(py::none());
    e["ev"] = f.ev ? py::object(py::float_(*f.ev)) : py::object(py::none());
    files.append(e);
  }
  d["files"] = files;
  d["bracket"] = s.bracket;
  d["color_space"] = s.colorSpace;
  d["colorspace"] = s.colorSpace;  // the old spelling, kept for existing readers (deprecated)
  return d;
}

py::list pairsList(const CaptureManifest& m) {
  py::list out;
  for (const auto& p : m.pairs) {
    py::dict d;
    d["index"] = p.index;
    d["observation"] = sideDict(p.observation);
    d["illumination"] = sideDict(p.illumination);
    d["skip"] = p.skip;
    out.append(d);
  }
  return out;
}

}  // namespace

void bindIoManifest(py::module_& m) {
  py::class_<CaptureManifest>(m, "Manifest", R"doc(A capture manifest (TOML or JSON; docs/capture_manifest.md):
the geometry, the working colour space and the observation/illumination pairs, each a file or an
exposure bracket with its exposure and colour space. Load with vitrail.load_manifest(path).)doc")
      .def_property_readonly("path", [](const CaptureManifest& c) { return c.path; })
      .def_property_readonly("folder", [](const CaptureManifest& c) { return c.folder; },
                             "The folder relative paths resolve against.")
      .def_property_readonly("working_space", [](const CaptureManifest& c) { return c.workingSpace; })
      .def_property_readonly("geometry", [](const CaptureManifest& c) { return c.geometry.toBandGeometry(); },
                             "The BandGeometry (camera/light sizes, window, and the affine map, homography, map file or "
                             "calibration result the manifest gives).")
      .def_property_readonly("geometry_dict", [](const CaptureManifest& c) { return geometryDict(c.geometry); })
      .def_property_readonly("calibration", [](const CaptureManifest& c) -> py::object {
        if (c.calibration.empty()) return py::none();
        py::dict d;
        py::list frames;
        for (const ManifestImage& f : c.calibration.frames) frames.append(sideDict(f));
        d["frames"] = frames;
        d["period"] = c.calibration.period > 0 ? py::object(py::int_(c.calibration.period)) : py::object(py::none());
        d["output"] = c.calibration.output;
        d["pending"] = !c.geometry.pendingCalibration.empty();
        return d;
      }, "The [calibration] table: frames (as pairs' sides), period (None = default), output folder, and "
         "whether its result is still pending; None when the manifest names no calibration frames.")
      .def_property_readonly("pairs", &pairsList, "Every pair as a dict (files resolved to absolute paths), skipped ones included.")
      .def_property_readonly("frames", [](const CaptureManifest& c) { return c.usedPairs(); }, "Pairs not skipped.")
      .def_property_readonly("skipped", [](const CaptureManifest& c) {
        py::list l;
        for (const auto& p : c.pairs)
          if (!p.skip.empty()) l.append(py::make_tuple(p.index, p.skip));
        return l;
      }, "[(index, reason)] of the skipped pairs.")
      .def("check", [](const CaptureManifest& c, py::object config) {
             const ColorConfig cfg = colorConfigArg(config);
             std::vector<std::string> problems;
             {
               py::gil_scoped_release nogil;
               problems = checkManifest(c, cfg);
             }
             return problems;
           },
           py::arg("config") = py::none(),
           "Every problem found reading the headers of every file (missing files, sizes, channels, exposures,\n"
           "colour spaces), one message each naming the file; [] if the manifest is usable.")
      .def("source", [](const CaptureManifest& c, const std::string& side, py::object config) {
             const ManifestSide s = fromName(manifestSideFromName, side, "Manifest.source");
             const ColorConfig cfg = colorConfigArg(config);
             py::gil_scoped_release nogil;
             return std::make_shared<FileStackSource>(c, s, cfg);
           },
           py::arg("side"), py::arg("config") = py::none(), "A FileStackSource over one side (headers checked now).")
      .def("calibration_source", [](const CaptureManifest& c, py::object config) {
             if (c.calibration.empty())
               throw py::value_error("Manifest.calibration_source: '" + c.path + "' names no calibration frames "
                                     "([calibration] frames = [...])");
             // The frames as the observations of a manifest of their own, so that they are read,
             // merged and converted into the working space exactly as the pairs are.
             CaptureManifest frames = c;
             frames.pairs.clear();
             for (std::size_t i = 0; i < c.calibration.frames.size(); ++i) {
               ManifestPair p;
               p.index = int(i);
               p.observation = c.calibration.frames[i];
               frames.pairs.push_back(std::move(p));
             }
             const ColorConfig cfg = colorConfigArg(config);
             py::gil_scoped_release nogil;
             return std::make_shared<FileStackSource>(frames, ManifestSide::Observations, cfg);
           },
           py::arg("config") = py::none(),
           "A FileStackSource over the calibration frames, in the working space (frame i = calibration.frames[i]).")
      .def("save", [](const CaptureManifest& c, py::object path) {
             const std::string p = fsPath(path);
             py::gil_scoped_release nogil;
             saveManifest(c, p);
           },
           py::arg("path"), "Writes the manifest as TOML (.toml) or JSON (.json), paths relative to its folder.")
      .def("__repr__", [](const CaptureManifest& c) {
        return detail::concat("<vitrail.Manifest '", c.path, "': ", c.usedPairs(), " pair(s) of ", c.pairs.size(),
                              ", camera ", c.geometry.camera.width, "x", c.geometry.camera.height, ", light ",
                              c.geometry.light.width, "x", c.geometry.light.height, ", window ", c.geometry.window, ">");
      });

  m.def("_load_manifest", [](py::object path, bool check, py::object config) {
          const std::string p = fsPath(path);
          const ColorConfig cfg = colorConfigArg(config);
          py::gil_scoped_release nogil;
          return loadManifest(p, cfg, check);
        },
        py::arg("path"), py::arg("check") = true, py::arg("config") = py::none());
  m.def("_manifest_for_folder", [](py::object folder, const std::string& observations, const std::string& illuminations,
                                   const std::string& workingSpace, const std::string& obsSpace,
                                   const std::string& illSpace, int window, int bracket, std::vector<double> ev,
                                   py::object config) {
          ManifestFolderOptions o;
          o.observations = observations;
          o.illuminations = illuminations;
          o.workingSpace = workingSpace;
          o.observationColorSpace = obsSpace;
          o.illuminationColorSpace = illSpace;
          o.window = window;
          o.bracket = bracket;
          o.bracketEv = std::move(ev);
          const std::string f = fsPath(folder);
          const ColorConfig cfg = colorConfigArg(config);
          py::gil_scoped_release nogil;
          return manifestForFolder(f, o, cfg);
        },
        py::arg("folder"), py::arg("observations"), py::arg("illuminations"), py::arg("working_space"),
        py::arg("observation_color_space"), py::arg("illumination_color_space"), py::arg("window"),
        py::arg("bracket") = ManifestFolderOptions{}.bracket, py::arg("ev") = ManifestFolderOptions{}.bracketEv,
        py::arg("config") = py::none());
}

}  // namespace vitrail::python
