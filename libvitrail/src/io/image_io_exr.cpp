// SPDX-License-Identifier: Apache-2.0
// Image files through OpenEXR alone: the back end of io/image_io.h in builds without
// OpenImageIO (VITRAIL_WITH_OIIO=OFF), which is what the Blender extension ships. OIIO 2.4's
// dependency tree (ffmpeg, OpenCV, OpenVDB, ...) cannot travel in a portable wheel, while the
// OpenEXR the LTM files need is there anyway. Other formats get an error that says so, naming
// the file. The behaviour for EXR files follows image_io.cpp: channels R, G, B, A first, then
// the rest by name; regions relative to the data window; unassociated alpha; atomic writes.
#include "vitrail/io/image_io.h"

#include "vitrail/model/atomic_file.h"

#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <ImfMultiPartInputFile.h>
#include <ImfOutputFile.h>
#include <ImfStandardAttributes.h>
#include <ImfStringAttribute.h>
#include <ImfTestFile.h>
#include <ImfTiledOutputFile.h>
#include <ImfVersion.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <system_error>
#include <unistd.h>

#include "image_channels.h"
#include "vitrail/color/color.h"
#include "vitrail/model/error.h"

namespace fs = std::filesystem;

namespace vitrail {

namespace {

constexpr const char* kWhy =
    "this vitrail build reads and writes OpenEXR images only (built without OpenImageIO, as the Blender "
    "extension is); convert the file to OpenEXR (e.g. `oiiotool in.png -o in.exr`) or use the full build";

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

void checkExr(const std::string& path) {
  std::error_code ec;
  const auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw IoError("cannot read image '" + path + "': no such file");
  if (fs::is_directory(st)) throw IoError("cannot read image '" + path + "': is a directory, expected an image file");
  char magic[4] = {0, 0, 0, 0};
  std::ifstream f(path, std::ios::binary);
  f.read(magic, 4);
  if (!f || !Imf::isImfMagic(magic)) throw IoError("cannot read image '" + path + "': not an OpenEXR file; " + kWhy);
}

// Channels in the order image_io.cpp (OIIO) gives them: R, G, B, A, then the others by name.
std::vector<std::string> orderedChannels(const Imf::ChannelList& list) {
  std::vector<std::string> names, rest;
  for (const char* c : {"R", "G", "B", "A"})
    if (list.findChannel(c)) names.push_back(c);
  for (auto it = list.begin(); it != list.end(); ++it) {
    const std::string n = it.name();
    if (n != "R" && n != "G" && n != "B" && n != "A") rest.push_back(n);
  }
  std::sort(rest.begin(), rest.end());
  names.insert(names.end(), rest.begin(), rest.end());
  return names;
}

template <class F>
auto guarded(const std::string& path, const char* what, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw IoError(detail::concat("cannot ", what, " image '", path, "': ", e.what()));
  }
}

// Reads rows [y0, y1) (data-window relative) of the first `C` ordered channels as float into
// `rows` (y1 - y0 rows of the full data-window width).
void readRows(Imf::InputFile& in, const std::vector<std::string>& channels, int C, int y0, int y1,
              float* rows) {
  const Imath::Box2i dw = in.header().dataWindow();
  const int W = dw.max.x - dw.min.x + 1;
  const std::size_t xs = sizeof(float) * std::size_t(C), ys = xs * std::size_t(W);
  // Slices address pixel (x, y) of the file's coordinates: shift the base to row y0's origin.
  char* base = reinterpret_cast<char*>(rows) - std::ptrdiff_t(dw.min.x) * std::ptrdiff_t(xs) -
               std::ptrdiff_t(dw.min.y + y0) * std::ptrdiff_t(ys);
  Imf::FrameBuffer fb;
  for (int c = 0; c < C; ++c)
    fb.insert(channels[std::size_t(c)], Imf::Slice(Imf::FLOAT, base + sizeof(float) * c, xs, ys));
  in.setFrameBuffer(fb);
  in.readPixels(dw.min.y + y0, dw.min.y + y1 - 1);
}


Imf::Compression compressionOf(const std::string& path, const std::string& name) {
  const std::string n = lower(name);
  if (n.empty() || n == "zip") return Imf::ZIP_COMPRESSION;
  if (n == "none") return Imf::NO_COMPRESSION;
  if (n == "rle") return Imf::RLE_COMPRESSION;
  if (n == "zips") return Imf::ZIPS_COMPRESSION;
  if (n == "piz") return Imf::PIZ_COMPRESSION;
  if (n == "pxr24") return Imf::PXR24_COMPRESSION;
  if (n == "b44") return Imf::B44_COMPRESSION;
  if (n == "b44a") return Imf::B44A_COMPRESSION;
  if (n == "dwaa") return Imf::DWAA_COMPRESSION;
  if (n == "dwab") return Imf::DWAB_COMPRESSION;
  throw InvalidArgument("writeImage('" + path + "'): unknown OpenEXR compression '" + name +
                        "'; expected none, rle, zips, zip, piz, pxr24, b44, b44a, dwaa or dwab");
}

}  // namespace

ImageInfo imageInfo(const std::string& path) {
  checkExr(path);
  return guarded(path, "read", [&] {
    Imf::InputFile in(path.c_str());
    const Imf::Header& h = in.header();
    const Imath::Box2i dw = h.dataWindow();
    ImageInfo info;
    info.path = path;
    info.format = "openexr";
    info.size = {dw.max.x - dw.min.x + 1, dw.max.y - dw.min.y + 1};
    info.channelNames = orderedChannels(h.channels());
    info.channels = int(info.channelNames.size());
    const auto a = std::find(info.channelNames.begin(), info.channelNames.end(), "A");
    info.alphaChannel = a == info.channelNames.end() ? -1 : int(a - info.channelNames.begin());
    if (info.channels > 0) {
      const Imf::PixelType t = h.channels().findChannel(info.channelNames[0])->type;
      info.pixelType = t == Imf::HALF ? "half" : t == Imf::FLOAT ? "float" : "uint";
    }
    info.tiled = h.hasTileDescription();
    if (info.tiled) info.tile = {int(h.tileDescription().xSize), int(h.tileDescription().ySize)};
    if (const auto* s = h.findTypedAttribute<Imf::StringAttribute>("vitrail:colorSpace")) info.colorSpace = s->value();
    else if (const auto* o = h.findTypedAttribute<Imf::StringAttribute>("oiio:ColorSpace")) info.colorSpace = o->value();
    if (Imf::hasExpTime(h)) info.exposureTime = Imf::expTime(h);
    if (Imf::hasAperture(h)) info.fNumber = Imf::aperture(h);
    if (Imf::hasIsoSpeed(h)) info.isoSpeed = Imf::isoSpeed(h);
    info.subimages = Imf::MultiPartInputFile(path.c_str()).parts();
    return info;
  });
}

Image readImage(const std::string& path, int channels) {
  const ImageInfo info = imageInfo(path);
  require(channels >= 0, "readImage('", path, "'): channels must be >= 0, got ", channels);
  require(channels <= info.channels, "readImage('", path, "'): asked for ", channels,
          " channel(s) but the file has ", info.channels);
  const int C = channels == 0 ? info.channels : channels;
  if (info.size.width <= 0 || info.size.height <= 0 || C <= 0)
    throw IoError(detail::concat("cannot read image '", path, "': empty image (", info.size.width, "x",
                                 info.size.height, ", ", info.channels, " channel(s))"));
  Image out(info.size.height, info.size.width, C);
  guarded(path, "read", [&] {
    Imf::InputFile in(path.c_str());
    readRows(in, info.channelNames, C, 0, info.size.height, out.data());
    return 0;
  });
  return out;
}

void readImageRegion(const std::string& path, const Region& region, ImageView out) {
  require(region.width >= 0 && region.height >= 0, "readImageRegion('", path, "'): negative region size (",
          region.width, ", ", region.height, ")");
  require(out.width == region.width && out.height == region.height && out.channels >= 1,
          "readImageRegion('", path, "'): output is (", out.height, ", ", out.width, ", ", out.channels,
          "), the region needs (", region.height, ", ", region.width, ", C >= 1)");
  const ImageInfo info = imageInfo(path);
  const int C = out.channels;
  require(C <= info.channels, "readImageRegion('", path, "'): asked for ", C, " channel(s) but the file has ",
          info.channels);
  if (out.count()) std::fill(out.data, out.data + out.count(), 0.f);
  const int W = info.size.width, H = info.size.height;
  const int x0 = std::max(region.x, 0), x1 = std::min(region.x + region.width, W);
  const int y0 = std::max(region.y, 0), y1 = std::min(region.y + region.height, H);
  if (x1 <= x0 || y1 <= y0) return;
  std::vector<float> rows(std::size_t(y1 - y0) * W * C);
  guarded(path, "read", [&] {
    Imf::InputFile in(path.c_str());
    readRows(in, info.channelNames, C, y0, y1, rows.data());
    return 0;
  });
  for (int y = y0; y < y1; ++y)
    std::memcpy(out.pixel(y - region.y, x0 - region.x), rows.data() + (std::size_t(y - y0) * W + x0) * C,
                sizeof(float) * std::size_t(x1 - x0) * C);
}

void writeImage(const std::string& path, ConstImageView image, const ImageWriteOptions& options) {
  require(image.width > 0 && image.height > 0 && image.channels > 0, "writeImage('", path,
          "'): expected a non-empty (H, W, C) image, got (", image.height, ", ", image.width, ", ", image.channels, ")");
  require(image.data != nullptr, "writeImage('", path, "'): null image data");
  const fs::path target(path);
  if (lower(target.extension().string()) != ".exr")
    throw IoError("cannot write image '" + path + "': not an .exr file name; " + kWhy);
  std::error_code ec;
  const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  if (!fs::is_directory(parent, ec))
    throw IoError("cannot write image '" + path + "': folder '" + parent.string() + "' does not exist");
  const std::string type = lower(options.pixelType);
  if (!type.empty() && type != "float" && type != "half")
    throw InvalidArgument("writeImage('" + path + "'): pixel type '" + options.pixelType +
                          "' is not one OpenEXR stores here; expected 'float', 'half' or ''");
  const Imf::PixelType pt = type == "half" ? Imf::HALF : Imf::FLOAT;
  Imf::Header header(image.width, image.height);
  header.compression() = compressionOf(path, options.compression);
  const std::vector<std::string> names = io_detail::channelNamesFor(image.channels);
  for (const auto& n : names) header.channels().insert(n, Imf::Channel(pt));
  if (!options.colorSpace.empty()) header.insert("vitrail:colorSpace", Imf::StringAttribute(options.colorSpace));
  if (options.tile > 0) header.setTileDescription(Imf::TileDescription(options.tile, options.tile));

  // Half channels are converted by OpenEXR from the float slices below.
  const std::size_t xs = sizeof(float) * std::size_t(image.channels), ys = xs * std::size_t(image.width);
  Imf::FrameBuffer fb;
  for (int c = 0; c < image.channels; ++c)
    fb.insert(names[std::size_t(c)],
              Imf::Slice(Imf::FLOAT, const_cast<char*>(reinterpret_cast<const char*>(image.data + c)), xs, ys));
  // Same extension on the temporary: the image library picks the format by it.
  AtomicFile file(path, "writeImage", target.extension().string());
  const std::string& tmp = file.temporary();
  try {
    if (options.tile > 0) {
      Imf::TiledOutputFile out(tmp.c_str(), header);
      out.setFrameBuffer(fb);
      out.writeTiles(0, out.numXTiles() - 1, 0, out.numYTiles() - 1);
    } else {
      Imf::OutputFile out(tmp.c_str(), header);
      out.setFrameBuffer(fb);
      out.writePixels(image.height);
    }
  } catch (const std::exception& e) {
    throw IoError("cannot write image '" + path + "': " + e.what());
  }
  file.commit();
}

void writePreview(ConstImageView, const std::string& path, const std::string&, const std::string&,
                  const std::string&, const ColorConfig*) {
  throw IoError("cannot write preview '" + path + "': previews are PNG/JPEG, and " + kWhy);
}

}  // namespace vitrail
