// Error codes of the brickstore module (import, store format, cache).
#pragma once

#include <stdexcept>
#include <string>
#include <system_error>

namespace volstream::brickstore {

/// Why an import or store operation failed. Values are never renumbered; each has
/// a distinct message (errorCategory().message(value)).
enum class Errc : int {
  kIo = 1,                   ///< open/read/write/fsync/rename failed (errno in the message)
  kTruncated = 2,            ///< the file ends before the data its header promises
  kBadHeader = 3,            ///< a header field is malformed or inconsistent
  kUnsupportedType = 4,      ///< a voxel/data type volstream does not read
  kSizeMismatch = 5,         ///< file size disagrees with dims x type
  kDimensionsTooLarge = 6,   ///< dims beyond kMaxAxisVoxels or kMaxTotalVoxels
  kMissingSlice = 7,         ///< a slice of a stack is absent
  kNoFloatGrid = 8,          ///< an OpenVDB file without a float grid
  kInvalidArgument = 9,      ///< an option or spec the caller gave is invalid
  kUnknownFormat = 10,       ///< the input's format could not be determined
  kCorruptCompression = 11,  ///< gzip/zstd stream is corrupt
  kInconsistentSlices = 12,  ///< slices of a stack differ in size, channels or type
  kBadMagic = 20,            ///< a store file does not start/end with the magic
  kUnsupportedVersion = 21,  ///< a store of a version this reader does not know
  kChecksumMismatch = 22,    ///< a payload or the index fails its checksum
  kIndexOutOfRange = 23,     ///< an index entry points outside the file
  kCorruptStore = 24,        ///< any other structural inconsistency of a store
  kNoSuchBrick = 25,         ///< the key names no brick of the store
  kDecodeFailed = 26,        ///< the codec rejected a payload
  kCancelled = 27,           ///< the operation was cancelled
  kNotFound = 28,            ///< a remote store answered 404: no such object
  kAccessDenied = 29,        ///< a remote store answered 401 or 403
  kRangeRejected = 30,       ///< a remote store answered 416 to a range inside the object
  kSourceChanged = 31,       ///< the source's size or ETag changed since it was opened
};

/// The category behind Errc; name() is "volstream.brickstore".
const std::error_category& errorCategory() noexcept;

inline std::error_code make_error_code(Errc e) noexcept {
  return {static_cast<int>(e), errorCategory()};
}

/// Classes of brick read errors, whatever their category (Beast's error /
/// condition pair): `if (ec == Condition::kDecodeFailed)` matches every
/// codec::Errc as well as Errc::kDecodeFailed. Values are never renumbered.
enum class Condition : int {
  kIoFailed = 1,  ///< the bytes could not be read: any errno, Errc::kIo, Errc::kTruncated,
                  ///< kNotFound, kAccessDenied, kRangeRejected, kSourceChanged, and
                  ///< an HTTP source's transport and status errors
  kCorruptData =
      2,  ///< read, but wrong: kChecksumMismatch, kIndexOutOfRange, kCorruptStore, kBadMagic
  kDecodeFailed = 3,  ///< the codec rejected the payload: any codec::Errc, Errc::kDecodeFailed
};

/// The category behind Condition; name() is "volstream.brickstore.condition".
const std::error_category& conditionCategory() noexcept;

inline std::error_condition make_error_condition(Condition c) noexcept {
  return {static_cast<int>(c), conditionCategory()};
}

/// The Errc that best names `ec` for an Error: `ec` itself if it is one, else
/// its Condition's (kIo, kCorruptStore, kDecodeFailed).
Errc toErrc(const std::error_code& ec) noexcept;

/// The exception cold paths (open, import, build) throw. what() is a single line
/// that names the file and the problem, e.g. "scan.nii.gz: truncated gzip stream".
class Error : public std::runtime_error {
 public:
  Error(Errc code, const std::string& message) : std::runtime_error(message), code_(code) {}
  Errc errc() const noexcept { return code_; }
  std::error_code code() const noexcept { return make_error_code(code_); }

 private:
  Errc code_;
};

}  // namespace volstream::brickstore

template <>
struct std::is_error_code_enum<volstream::brickstore::Errc> : std::true_type {};
template <>
struct std::is_error_condition_enum<volstream::brickstore::Condition> : std::true_type {};
