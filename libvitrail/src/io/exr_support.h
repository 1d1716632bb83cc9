// SPDX-License-Identifier: Apache-2.0
// Internal to libvitrail (not installed): the OpenEXR plumbing shared by the LTM and dictionary
// files — POSIX streams with atomic commit, a bounded pre-parser of EXR headers that runs before
// OpenEXR sees a file, typed attribute helpers and the translation of OpenEXR's exceptions.
// This is the only place besides ltm_file.cpp / dictionary_file.cpp that includes OpenEXR.
#pragma once

#include <ImfHeader.h>
#include <ImfIO.h>
#include <ImfMultiPartInputFile.h>
#include <ImfMultiPartOutputFile.h>

#include <cstdint>
#include <exception>
#include <map>
#include <memory>
#include <new>
#include <string>
#include <vector>

#include "vitrail/model/atomic_file.h"
#include "vitrail/io/ltm_file.h"
#include "vitrail/model/error.h"

namespace vitrail::io_detail {

// ----------------------------------------------------------------------------------------
// Limits. A file is checked against them before OpenEXR allocates anything for it.

constexpr int kMaxParts = 8;
constexpr std::uint64_t kMaxHeaderBytes = std::uint64_t(256) << 20;  // all headers together
constexpr int kMaxTileEdge = 4096;
constexpr std::uint64_t kMaxTileArea = std::uint64_t(1) << 20;
constexpr int kMaxDimension = 1 << 30;
/// No lossless EXR codec expands data by more than about 1032:1 (zlib's bound; RLE is 64:1,
/// PIZ lower): pixel data declared larger than this many times the file is a corrupt file, not
/// an allocation to attempt.
constexpr std::uint64_t kMaxExpansion = 4096;
constexpr std::uint64_t kExpansionSlack = std::uint64_t(64) << 20;

// ----------------------------------------------------------------------------------------
// Streams.

/// A file opened for reading, with positioned reads, byte counting and the reason of the
/// first failure (so that an exception OpenEXR rewrapped can still be classified).
class FileReader {
 public:
  /// \throw IoError naming `path` if it cannot be opened or is not a regular file.
  FileReader(const std::string& path, const char* op);
  ~FileReader();
  FileReader(const FileReader&) = delete;
  FileReader& operator=(const FileReader&) = delete;

  std::uint64_t size() const { return size_; }
  const std::string& path() const { return path_; }
  /// Reads exactly n bytes at `offset`; returns false (and sets hitEnd) at end of file.
  /// \throw IoError on a read error.
  bool readAt(std::uint64_t offset, char* dst, std::size_t n);
  bool hitEnd() const { return hitEnd_; }
  bool ioFailed() const { return !ioMessage_.empty(); }
  const std::string& ioMessage() const { return ioMessage_; }
  std::uint64_t bytesRead() const { return bytesRead_; }

 private:
  std::string path_;
  const char* op_;
  int fd_ = -1;
  std::uint64_t size_ = 0;
  std::uint64_t bytesRead_ = 0;
  bool hitEnd_ = false;
  std::string ioMessage_;
};

/// OpenEXR input stream over a FileReader: reading past the end throws Iex::InputExc.
class ExrIStream : public Imf::IStream {
 public:
  explicit ExrIStream(FileReader& file);
  bool read(char c[], int n) override;
  std::uint64_t tellg() override { return pos_; }
  void seekg(std::uint64_t pos) override { pos_ = pos; }

 private:
  FileReader& file_;
  std::uint64_t pos_ = 0;
};

/// An OpenEXR output stream into an AtomicFile (model/atomic_file.h): renamed over `path` by
/// `commit()`, removed if never committed. Its write failures are remembered, because
/// OpenEXR's destructors swallow the exceptions of their last writes (the offset tables).
class ExrOutputFile {
 public:
  /// \throw IoError if the temporary cannot be created (missing or read-only directory).
  ExrOutputFile(const std::string& path, const char* op);
  ~ExrOutputFile();
  ExrOutputFile(const ExrOutputFile&) = delete;
  ExrOutputFile& operator=(const ExrOutputFile&) = delete;

  Imf::OStream& stream();
  /// Throws any remembered write failure, then AtomicFile::commit().
  void commit();
  /// Throws the remembered write failure, if any.
  void checkWrites() const;

 private:
  class Stream;
  AtomicFile file_;
  const char* op_;
  std::unique_ptr<Stream> stream_;
};

// ----------------------------------------------------------------------------------------
// The pre-parser: walks the magic, version and headers with explicit bounds, then the tile
// offset tables, and checks that every part's declared size is sane and consistent with its
// tile count and the file size. OpenEXR re-reads the same bytes afterwards.

struct ProbedAttribute {
  std::string type;
  std::string value;  // raw little-endian bytes
};

struct ProbedPart {
  std::map<std::string, ProbedAttribute> attributes;
  std::string name, type;
  int xMin = 0, yMin = 0, xMax = -1, yMax = -1;
  int tileX = 0, tileY = 0;
  std::int64_t chunks = 0;
  std::vector<std::uint64_t> offsets;
  std::uint64_t bytes = 0;  // sum of its chunks' sizes
  int width() const { return xMax - xMin + 1; }
  int height() const { return yMax - yMin + 1; }
  bool has(const std::string& attr) const { return attributes.count(attr) != 0; }
};

struct ExrProbe {
  int versionField = 0;
  std::vector<ProbedPart> parts;
  std::uint64_t tablesEnd = 0;  // end of headers and offset tables
};

/// \throw FormatError "<op>: '<path>': ..." if the file is not OpenEXR, not a VITRAIL file
///        (no `vitrail:formatVersion` on the first part), of another format version, or
///        structurally unsound (parts, data windows, tiles, offset tables, truncation).
ExrProbe probeExr(FileReader& file, const char* op);

// ----------------------------------------------------------------------------------------
// Attributes and errors.

/// Adds `vitrail:headerChecksum`: a 64-bit FNV-1a (16 hex digits) of every `vitrail:` attribute
/// and the data window of `h`, as stored in the file (name, type, size, value bytes, sorted by
/// name). EXR headers carry no checksum of their own, so this is what catches an attribute that
/// was edited or corrupted into a value that is still plausible. Call it last.
void signHeader(Imf::Header& h);

/// `vitrail:meta:<key>` attributes (and `vitrail:meta.int64:<key>`) from/to a Metadata.
void writeMetadata(Imf::Header& h, const Metadata& md, const char* op);
Metadata readMetadata(const Imf::Header& h);
/// Every `vitrail:` attribute of `h`, typed (int → int64, float/double → double, string →
/// string, anything else as text).
Metadata vitrailAttributes(const Imf::Header& h);
/// An int64 as an int attribute when it fits, else as a decimal string.
void setInt64(Imf::Header& h, const std::string& name, std::int64_t v);

/// Raises FormatError("<op>: '<path>': <what>").
[[noreturn]] void formatError(const std::string& op, const std::string& path, const std::string& what);

/// Typed access to required attributes of a header read from `path`: FormatError if missing
/// or of another type.
class HeaderReader {
 public:
  HeaderReader(const Imf::Header& h, std::string op, std::string path, std::string part)
      : h_(h), op_(std::move(op)), path_(std::move(path)), part_(std::move(part)) {}
  int integer(const char* name) const;
  std::int64_t int64(const char* name) const;  // int or decimal string
  double real(const char* name) const;
  std::string text(const char* name) const;
  std::string textOr(const char* name, const std::string& fallback) const;
  bool has(const char* name) const;
  [[noreturn]] void fail(const std::string& what) const;

 private:
  const Imf::Header& h_;
  std::string op_, path_, part_;
};

/// Runs `f`, turning every exception that is not already one of ours into FormatError (or
/// IoError when the underlying read failed), naming `op` and the path.
template <class F>
auto guardedRead(const char* op, FileReader& file, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const IoError&) {
    throw;
  } catch (const FormatError&) {
    throw;
  } catch (const Error&) {
    throw;
  } catch (const std::invalid_argument& e) {
    // Validation of what was read (Ltm::fromBand / fromCodes, BandGeometry): the file is bad.
    formatError(op, file.path(), e.what());
  } catch (const std::out_of_range& e) {
    formatError(op, file.path(), e.what());
  } catch (const std::bad_alloc&) {
    // Our own allocations are bounded by the file size, so this comes from a size OpenEXR
    // took from a corrupt chunk.
    formatError(op, file.path(), "corrupt: a chunk declares a size that cannot be allocated");
  } catch (const std::exception& e) {
    if (file.ioFailed()) throw IoError(std::string(op) + ": '" + file.path() + "': " + file.ioMessage());
    if (file.hitEnd()) formatError(op, file.path(), std::string("truncated file (") + e.what() + ")");
    formatError(op, file.path(), e.what());
  } catch (...) {
    formatError(op, file.path(), "unknown error while decoding");
  }
}

// ----------------------------------------------------------------------------------------
// The atom mosaic ("dictionary" part), shared by coded LTM files and dictionary files.

/// Grid columns of the mosaic of K atoms: ceil(sqrt(K)).
int atomColumns(int count);
/// Header of a "dictionary" part (name, tiles, one FLOAT channel "Y", atom attributes).
Imf::Header atomMosaicHeader(int count, int window, const LtmFileOptions& options);
/// Writes the K `[w][w]` atoms into part `part` of `out`.
void writeAtomMosaic(Imf::MultiPartOutputFile& out, int part, int count, int window, const float* atoms);
/// Reads and checks the atom mosaic of part `part`: returns `[K][w][w]`, sets count and window.
/// Values are not validated here (callers build an AtomSet or Dictionary, which check them),
/// but cells outside the K atoms must be 0.
std::vector<float> readAtomMosaic(Imf::MultiPartInputFile& in, int part, FileReader& file, const char* op,
                                  int& count, int& window);

/// The file's tile row at a time: tile columns [tx0, tx1] are read in chunks whose buffers stay
/// under this many bytes (at least one tile).
constexpr std::uint64_t kMaxBufferBytes = std::uint64_t(64) << 20;
/// Checks that `bytes` of pixel data can come from a file of `fileBytes` (see kMaxExpansion).
void checkDeclaredSize(std::uint64_t bytes, FileReader& file, const char* op, const std::string& what);

/// Records the bytes a load read, for `detail::bytesReadByLastLoad`.
void recordBytesRead(std::uint64_t n);

/// OpenEXR's compression for ours.
int exrCompression(ExrCompression c, bool deep);
std::string compressionName(int exrCompression);
bool losslessCompression(int exrCompression);

}  // namespace vitrail::io_detail
