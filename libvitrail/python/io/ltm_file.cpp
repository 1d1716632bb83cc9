// SPDX-License-Identifier: Apache-2.0
// Bindings of io/ltm_file.h, the LTM files (OpenEXR): Ltm.save (the class is bound by
// model/ltm.cpp), save_ltm, load_ltm, load, load_region, inspect. Paths are str or os.PathLike;
// the GIL is released during every read and write.
#include "../common.h"
#include "vitrail/io/dictionary_file.h"
#include "vitrail/io/ltm_file.h"

namespace vitrail::python {

namespace {

LtmFileOptions optionsArg(const std::string& compression, int mosaicTile, int codeTile,
                          const std::optional<std::string>& colorSpace, const std::optional<std::string>& units) {
  LtmFileOptions o;
  o.compression = exrCompressionFromName(compression);
  o.mosaicTile = mosaicTile;
  o.codeTile = codeTile;
  o.colorSpace = colorSpace.value_or("");
  o.units = units.value_or("");
  return o;
}

py::dict infoDict(const LtmFileInfo& info) {
  py::dict d;
  d["path"] = info.path;
  d["kind"] = info.kind;
  d["format_version"] = info.formatVersion;
  d["library_version"] = info.libraryVersion;
  d["file_bytes"] = info.fileBytes;
  d["header_bytes"] = info.headerBytes;
  if (info.geometry) {
    const BandGeometry& g = *info.geometry;
    d["geometry"] = py::cast(g);
    d["camera_size"] = py::make_tuple(g.camera().width, g.camera().height);
    d["light_size"] = py::make_tuple(g.light().width, g.light().height);
    d["window"] = g.window();
    d["affine"] = g.hasAffine() ? py::cast(g.mapping().m) : py::none();
    d["map"] = mapKindName(g.mapKind());
    d["blind_pixels"] = g.blindPixels();
    d["channels"] = info.channels;
    d["coupling"] = info.coupling == Coupling::Coupled ? "coupled" : "per-channel";
    d["color_space"] = info.colorSpace;
    d["units"] = info.units;
  }
  if (info.atomCount) {
    d["atom_count"] = info.atomCount;
    d["atom_window"] = info.atomWindow;
  }
  if (info.kind == "coded") {
    d["shift"] = info.shift;
    d["terms"] = info.terms;
  }
  d["metadata"] = metadataDict(info.metadata);
  d["attributes"] = metadataDict(info.attributes);
  py::list parts;
  for (const LtmFilePart& p : info.parts) {
    py::dict q;
    q["name"] = p.name;
    q["type"] = p.type;
    q["size"] = py::make_tuple(p.size.width, p.size.height);
    q["tile"] = py::make_tuple(p.tile.width, p.tile.height);
    q["compression"] = p.compression;
    q["channels"] = p.channels;
    q["chunks"] = p.chunks;
    q["bytes"] = p.bytes;
    parts.append(q);
  }
  d["parts"] = parts;
  return d;
}

void saveImpl(const Ltm& t, const py::object& path, const std::string& compression, int mosaicTile, int codeTile,
              const std::optional<std::string>& colorSpace, const std::optional<std::string>& units) {
  const std::string p = fsPath(path);
  const LtmFileOptions o = optionsArg(compression, mosaicTile, codeTile, colorSpace, units);
  py::gil_scoped_release release;
  saveLtm(t, p, o);
}

const char* const kDefaultCompression = exrCompressionName(LtmFileOptions{}.compression);

constexpr const char* kSaveDoc = R"doc(
Writes this LTM (banded or coded) to an OpenEXR file, atomically: a failed save leaves no file
and leaves a previous file under the name intact.

compression is lossless: 'zip' (default), 'zips', 'piz', 'rle' or 'none'. mosaic_tile is the
tile edge of the band / dictionary mosaics in pixels (rounded up to whole windows), code_tile
that of the deep codes part in camera pixels. color_space (an OCIO name) and units default to
the metadata entries 'color_space' / 'units', else 'Linear Rec.709' / 'relative transmittance'.)doc";

}  // namespace

void bindIoLtmFile(py::module_& m) {
  m.attr("FORMAT_VERSION") = kLtmFormatVersion;  // the newest vitrail:formatVersion read and written
  // Re-open the Ltm class bound by bindModel to add the file methods (bindModel runs first).
  auto ltm = py::reinterpret_borrow<py::class_<Ltm>>(m.attr("Ltm"));
  ltm.def("save", &saveImpl, py::arg("path"), py::kw_only(), py::arg("compression") = kDefaultCompression,
          py::arg("mosaic_tile") = LtmFileOptions{}.mosaicTile, py::arg("code_tile") = LtmFileOptions{}.codeTile, py::arg("color_space") = py::none(),
          py::arg("units") = py::none(), kSaveDoc);
  m.def("save_ltm", &saveImpl, py::arg("ltm"), py::arg("path"), py::kw_only(), py::arg("compression") = kDefaultCompression,
        py::arg("mosaic_tile") = LtmFileOptions{}.mosaicTile, py::arg("code_tile") = LtmFileOptions{}.codeTile, py::arg("color_space") = py::none(),
        py::arg("units") = py::none(), kSaveDoc);

  m.def("load_ltm", [](const py::object& path) {
        const std::string p = fsPath(path);
        py::gil_scoped_release release;
        return loadLtm(p);
      },
      py::arg("path"), "Reads an LTM file (banded or coded, as saved).");
  m.def("load", [](const py::object& path) -> py::object {
        const std::string p = fsPath(path);
        std::string kind;
        {
          py::gil_scoped_release release;
          kind = inspectLtm(p).kind;
        }
        if (kind == "dictionary") {
          Dictionary d;
          {
            py::gil_scoped_release release;
            d = loadDictionaryExr(p);
          }
          return py::cast(std::move(d));
        }
        Ltm t;
        {
          py::gil_scoped_release release;
          t = loadLtm(p);
        }
        return py::cast(std::move(t));
      },
      py::arg("path"),
      "Reads a VITRAIL OpenEXR file: an Ltm (banded or coded) or, for a dictionary file, a Dictionary.\n"
      "Raises OSError (vitrail.IoError) if it cannot be read, vitrail.FormatError if it is not a valid file.");
  m.def("load_region", [](const py::object& path, int x0, int y0, int width, int height) {
        const std::string p = fsPath(path);
        py::gil_scoped_release release;
        return loadLtmRegion(p, x0, y0, width, height);
      },
      py::arg("path"), py::arg("x0"), py::arg("y0"), py::arg("width"), py::arg("height"),
      "Reads camera pixels [x0, x0+width) x [y0, y0+height) of an LTM file, touching only the tiles that\n"
      "cover them. The result maps the crop to the same light plane (an affine geometry with the same\n"
      "anchors), so it relights exactly as the same pixels of the whole LTM. Raises IndexError if the\n"
      "region leaves the camera.");
  m.def("inspect", [](const py::object& path) {
        const std::string p = fsPath(path);
        LtmFileInfo info;
        {
          py::gil_scoped_release release;
          info = inspectLtm(p);
        }
        return infoDict(info);
      },
      py::arg("path"),
      "Reads only the headers of an LTM or dictionary file: a dict with kind, sizes, geometry, channels,\n"
      "coupling, atoms, colour space, units, metadata, every vitrail: attribute and the parts (name, type,\n"
      "size, tile, compression, channels, chunks, bytes).");
}

}  // namespace vitrail::python
