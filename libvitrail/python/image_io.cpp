// SPDX-License-Identifier: Apache-2.0
// Bindings of image files (io/image_io.h), HDR bracket merging (io/hdr_merge.h), capture
// manifests (io/manifest.h) and file-backed stack sources (io/image_stack.h). Paths are str or
// os.PathLike; images are float32 (H, W, C); the GIL is released around file and pixel work.
#include <cstring>

#include "common.h"
#include "vitrail/color/color.h"
#include "vitrail/io/hdr_merge.h"
#include "vitrail/io/image_io.h"
#include "vitrail/io/image_stack.h"
#include "vitrail/io/manifest.h"

namespace vitrail::python {

void bindImageIo(py::module_& m);

namespace {

std::string pathArg(const py::handle& p) { return py::module_::import("os").attr("fspath")(p).cast<std::string>(); }

/// `(x, y, width, height)` or None (= everything, given `size`).
Region regionArg(const py::object& r, Size2 size, const char* what) {
  if (r.is_none()) return {0, 0, size.width, size.height};
  auto t = r.cast<std::vector<int>>();
  if (t.size() != 4)
    throw py::value_error(std::string(what) + ": expected region (x, y, width, height), got " + std::to_string(t.size()) +
                          " value(s)");
  if (t[2] < 0 || t[3] < 0) throw py::value_error(std::string(what) + ": region width and height must be >= 0");
  return {t[0], t[1], t[2], t[3]};
}

py::dict infoDict(const ImageInfo& i) {
  py::dict d;
  d["path"] = i.path;
  d["format"] = i.format;
  d["size"] = py::make_tuple(i.size.width, i.size.height);
  d["channels"] = i.channels;
  d["channel_names"] = i.channelNames;
  d["alpha_channel"] = i.alphaChannel;
  d["pixel_type"] = i.pixelType;
  d["tiled"] = i.tiled;
  d["tile"] = i.tiled ? py::object(py::make_tuple(i.tile.width, i.tile.height)) : py::object(py::none());
  d["color_space"] = i.colorSpace;
  d["exposure_time"] = i.exposureTime;
  d["f_number"] = i.fNumber;
  d["iso"] = i.isoSpeed;
  d["subimages"] = i.subimages;
  return d;
}

ColorConfig configArg(const py::object& config) {
  if (config.is_none()) return ColorConfig::current();
  if (!py::isinstance<ColorConfig>(config))
    throw py::type_error("config: expected a vitrail.ColorConfig or None");
  return config.cast<ColorConfig>();
}

py::dict geometryDict(const ManifestGeometry& g) {
  py::dict d;
  d["camera_size"] = py::make_tuple(g.camera.width, g.camera.height);
  d["light_size"] = py::make_tuple(g.light.width, g.light.height);
  d["window"] = g.window;
  if (g.affine) d["affine"] = std::vector<double>(g.affine->m.begin(), g.affine->m.end());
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
  d["colorspace"] = s.colorSpace;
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

HdrMergeOptions mergeOptions(double saturation, double knee, double clip, double shotNoise, double readNoise) {
  HdrMergeOptions o;
  o.saturation = saturation;
  o.knee = knee;
  o.clip = clip;
  o.shotNoise = shotNoise;
  o.readNoise = readNoise;
  return o;
}

}  // namespace

void bindImageIo(py::module_& m) {
  // --- image files -----------------------------------------------------------------------
  m.def("read_image", [](py::object path, int channels, py::object region) {
          const std::string p = pathArg(path);
          Image img;
          if (region.is_none()) {
            py::gil_scoped_release nogil;
            img = readImage(p, channels);
          } else {
            ImageInfo info;
            {
              py::gil_scoped_release nogil;
              info = imageInfo(p);
            }
            const Region r = regionArg(region, info.size, "read_image");
            if (channels < 0 || channels > info.channels)
              throw py::value_error("read_image('" + p + "'): channels must be in [0, " + std::to_string(info.channels) +
                                    "], got " + std::to_string(channels));
            img = Image(r.height, r.width, channels ? channels : info.channels);
            py::gil_scoped_release nogil;
            readImageRegion(p, r, img.view());
          }
          return toArray(std::move(img));
        },
        py::arg("path"), py::arg("channels") = 0, py::arg("region") = py::none(),
        R"doc(Reads an image file (EXR, TIFF, PNG, JPEG, HDR, ... anything OpenImageIO reads) as float32 (H, W, C).

Values as stored: integer formats normalised to [0, 1], floats as they are; no colour conversion
(see image_info()['color_space'] and vitrail.convert_colorspace). channels = 0 keeps every channel,
N keeps the first N. region = (x, y, width, height) reads only that rectangle, decoding only the
scanlines or tiles it touches; pixels outside the image are 0. Raises OSError naming the file.)doc");
  m.def("write_image", [](py::object path, py::object image, const std::string& pixelType,
                          const std::string& compression, const std::string& colorspace, int tile) {
          const std::string p = pathArg(path);
          FloatArray a = asFloatArray(image, "write_image: image");
          ConstImageView v = imageView(a, "write_image: image");
          ImageWriteOptions o{pixelType, compression, colorspace, tile};
          py::gil_scoped_release nogil;
          writeImage(p, v, o);
        },
        py::arg("path"), py::arg("image"), py::arg("pixel_type") = "", py::arg("compression") = "",
        py::arg("colorspace") = "", py::arg("tile") = 0,
        R"doc(Writes a (H, W, C) or (H, W) image; the format follows the extension. The file is written to a
temporary name beside it and renamed (atomic).

pixel_type: 'float', 'half', 'uint8', 'uint16' or '' (float for EXR/TIFF/HDR, so a round trip is
exact; uint8 for PNG/JPEG). Integer formats clamp to [0, 1] and round. colorspace is recorded
(oiio:ColorSpace), pixels are not converted. tile > 0 writes tiles where the format can.)doc");
  m.def("image_info", [](py::object path) {
          const std::string p = pathArg(path);
          ImageInfo i;
          {
            py::gil_scoped_release nogil;
            i = imageInfo(p);
          }
          return infoDict(i);
        },
        py::arg("path"),
        "The header of an image file as a dict: format, size (W, H), channels, channel_names, pixel_type,\n"
        "tiled, tile, color_space (as the file declares it, '' if unknown), exposure_time (EXIF seconds, 0 if\n"
        "absent), f_number, iso, subimages.");
  m.def("write_preview", [](py::object image, py::object path, const std::string& colorspace,
                            const std::string& display, const std::string& view, py::object config) {
          const std::string p = pathArg(path);
          FloatArray a = asFloatArray(image, "write_preview: image");
          ConstImageView v = imageView(a, "write_preview: image");
          const ColorConfig cfg = configArg(config);
          py::gil_scoped_release nogil;
          writePreview(v, p, colorspace, display, view, &cfg);
        },
        py::arg("image"), py::arg("path"), py::arg("colorspace") = "Linear Rec.709", py::arg("display") = "sRGB",
        py::arg("view") = "", py::arg("config") = py::none(),
        R"doc(Writes an 8-bit preview (PNG, JPEG, ...) of a scene-referred image in `colorspace` through the
OCIO display and view of the config (view '' = the display's default, e.g. 'Standard'; see
ColorConfig().displays and .views(display)). C = 1 (grey), 2 (grey + alpha), 3 or 4.)doc");

  // --- HDR brackets ----------------------------------------------------------------------
  m.def("merge_brackets", [](py::object images, std::vector<double> exposures, double saturation, double knee,
                             double clip, double shotNoise, double readNoise, py::object colorspace,
                             const std::string& workingSpace, py::object config) {
          py::list list = py::list(images);
          std::vector<FloatArray> arrays;
          std::vector<ConstImageView> views;
          for (std::size_t i = 0; i < list.size(); ++i) {
            const std::string what = "merge_brackets: images[" + std::to_string(i) + "]";
            arrays.push_back(asFloatArray(list[i], what.c_str()));
            views.push_back(imageView(arrays.back(), what.c_str()));
          }
          const HdrMergeOptions o = mergeOptions(saturation, knee, clip, shotNoise, readNoise);
          std::optional<ColorProcessor> proc;
          if (!colorspace.is_none()) proc = configArg(config).processor(colorspace.cast<std::string>(), workingSpace);
          HdrMergeResult r;
          {
            py::gil_scoped_release nogil;
            if (proc) {
              // Saturation judged on the stored values, the values taken once linearised.
              std::vector<Image> linear;
              std::vector<ConstImageView> lv;
              for (const auto& v : views) {
                linear.emplace_back(v.height, v.width, v.channels);
                if (v.count()) std::copy(v.data, v.data + v.count(), linear.back().data());
                applyColor(*proc, linear.back().view());
              }
              for (const auto& l : linear) lv.push_back(l.view());
              r = mergeBrackets(views, lv, exposures, o);
            } else {
              r = mergeBrackets(views, exposures, o);
            }
          }
          py::dict report;
          report["saturated_pixels"] = r.saturatedPixels;
          report["pixels"] = std::int64_t(r.image.height()) * r.image.width();
          return py::make_tuple(toArray(std::move(r.image)), report);
        },
        py::arg("images"), py::arg("exposures"), py::arg("saturation") = HdrMergeOptions{}.saturation,
        py::arg("knee") = HdrMergeOptions{}.knee, py::arg("clip") = HdrMergeOptions{}.clip,
        py::arg("shot_noise") = HdrMergeOptions{}.shotNoise, py::arg("read_noise") = HdrMergeOptions{}.readNoise,
        py::arg("colorspace") = py::none(), py::arg("working_space") = "Linear Rec.709",
        py::arg("config") = py::none(),
        R"doc(Merges an exposure bracket into one linear HDR image: returns (image, report).

images: a list of (H, W, C) arrays of one size, as stored (values in [0, clip]); exposures: their
relative exposures (seconds, or 2**EV), any order. Each pixel is the weighted mean of the
exposure-normalised values v_i / t_i, with weights h(v_i) t_i^2 / (shot_noise t_i x + read_noise^2):
inverse variance under a Poisson-Gaussian noise model (x: a first estimate) times a hat h that falls
smoothly from 1 at knee*clip to 0 at saturation*clip, judged on the pixel's largest channel.
Pixels saturated in every exposure take the shortest exposure's (clipped) value and are counted in
report['saturated_pixels']. colorspace: the images' colour space when not already linear in
working_space (e.g. 'sRGB' for JPEGs): values are converted through OCIO, saturation judged on the
stored values.)doc");

  // --- manifests and file stack sources --------------------------------------------------
  // A subclass of vitrail.StackSource (bound by tiled.cpp, before this file), so that
  // recover_tiled reads it natively, region by region, without the GIL.
  py::class_<FileStackSource, StackSource, std::shared_ptr<FileStackSource>>(m, "FileStackSource", R"doc(One side (observations or
illuminations) of a capture manifest as a stack of frames read from files, region by region:
brackets merged on the fly, converted into the manifest's working colour space, divided by the
exposure. Frames are the pairs not skipped, in manifest order. Thread-safe.)doc")
      .def("__len__", &FileStackSource::frames)
      .def_property_readonly("shape", [](const FileStackSource& s) {
        return py::make_tuple(s.frames(), s.size().height, s.size().width, s.channels());
      }, "(P, H, W, C) of read_all()")
      .def_property_readonly("side", [](const FileStackSource& s) {
        return s.side() == ManifestSide::Observations ? "observations" : "illuminations";
      })
      .def_property_readonly("saturated_pixels", &FileStackSource::saturatedPixels,
                             "Pixels found saturated in every exposure of a bracket so far (counted per read).")
      .def("pair_index", &FileStackSource::pairIndex, py::arg("frame"), "Manifest index of the pair behind a frame.")
      .def("read", [](const FileStackSource& s, int frame, int x, int y, int width, int height) {
             if (width < 0 || height < 0) throw py::value_error("FileStackSource.read: negative region size");
             Image out(height, width, s.channels());
             {
               py::gil_scoped_release nogil;
               s.read(frame, Region{x, y, width, height}, out.view());
             }
             return toArray(std::move(out));
           },
           py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("width"), py::arg("height"))
      .def("read", [](const FileStackSource& s, int frame, py::object region) {
             const Region r = regionArg(region, s.size(), "FileStackSource.read");
             Image out(r.height, r.width, s.channels());
             {
               py::gil_scoped_release nogil;
               s.read(frame, r, out.view());
             }
             return toArray(std::move(out));
           },
           py::arg("frame"), py::arg("region") = py::none(),
           "Frame `frame` (or its region (x, y, width, height)) as float32 (h, w, C) in the working space.")
      .def("read_all", [](const FileStackSource& s, py::object region, int threads, py::object progress) {
             const Region r = regionArg(region, s.size(), "FileStackSource.read_all");
             PyProgress cb(progress);
             Progress pr = cb.get();
             ImageStack st = runWithProgress(cb, [&] { return readStack(s, r, threads, pr); });
             return toArray(std::move(st));
           },
           py::arg("region") = py::none(), py::arg("threads") = 0, py::arg("progress") = py::none(),
           "Every frame (or a region of each) as a float32 (P, h, w, C) stack; progress(fraction) may cancel.")
      .def("__repr__", [](const FileStackSource& s) {
        return detail::concat("<vitrail.FileStackSource ", s.side() == ManifestSide::Observations ? "observations" : "illuminations",
                              ": ", s.frames(), " frame(s) of ", s.size().width, "x", s.size().height, "x", s.channels(), ">");
      });

  py::class_<CaptureManifest>(m, "Manifest", R"doc(A capture manifest (TOML or JSON; docs/capture_manifest.md):
the geometry, the working colour space and the observation/illumination pairs, each a file or an
exposure bracket with its exposure and colour space. Load with vitrail.load_manifest(path).)doc")
      .def_property_readonly("path", [](const CaptureManifest& c) { return c.path; })
      .def_property_readonly("folder", [](const CaptureManifest& c) { return c.folder; },
                             "The folder relative paths resolve against.")
      .def_property_readonly("working_space", [](const CaptureManifest& c) { return c.workingSpace; })
      .def_property_readonly("geometry", [](const CaptureManifest& c) { return c.geometry.toBandGeometry(); },
                             "The BandGeometry (camera/light sizes, window, optional affine).")
      .def_property_readonly("geometry_dict", [](const CaptureManifest& c) { return geometryDict(c.geometry); })
      .def_property_readonly("pairs", &pairsList, "Every pair as a dict (files resolved to absolute paths), skipped ones included.")
      .def_property_readonly("frames", [](const CaptureManifest& c) { return c.usedPairs(); }, "Pairs not skipped.")
      .def_property_readonly("skipped", [](const CaptureManifest& c) {
        py::list l;
        for (const auto& p : c.pairs)
          if (!p.skip.empty()) l.append(py::make_tuple(p.index, p.skip));
        return l;
      }, "[(index, reason)] of the skipped pairs.")
      .def("check", [](const CaptureManifest& c, py::object config) {
             const ColorConfig cfg = configArg(config);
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
             ManifestSide s;
             if (side == "observations") s = ManifestSide::Observations;
             else if (side == "illuminations") s = ManifestSide::Illuminations;
             else throw py::value_error("Manifest.source: side must be 'observations' or 'illuminations', got '" + side + "'");
             const ColorConfig cfg = configArg(config);
             py::gil_scoped_release nogil;
             return std::make_shared<FileStackSource>(c, s, cfg);
           },
           py::arg("side"), py::arg("config") = py::none(), "A FileStackSource over one side (headers checked now).")
      .def("save", [](const CaptureManifest& c, py::object path) {
             const std::string p = pathArg(path);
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
          const std::string p = pathArg(path);
          const ColorConfig cfg = configArg(config);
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
          const std::string f = pathArg(folder);
          const ColorConfig cfg = configArg(config);
          py::gil_scoped_release nogil;
          return manifestForFolder(f, o, cfg);
        },
        py::arg("folder"), py::arg("observations"), py::arg("illuminations"), py::arg("working_space"),
        py::arg("observation_colorspace"), py::arg("illumination_colorspace"), py::arg("window"),
        py::arg("bracket") = 0, py::arg("ev") = std::vector<double>{}, py::arg("config") = py::none());
}

}  // namespace vitrail::python
