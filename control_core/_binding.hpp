// What the compiled modules of control_core share on pybind11: array inputs as Eigen references (a
// C-contiguous float64 array read in place, anything else array-like copied once by pybind11's Eigen
// caster) with their shapes checked by name; in-place outputs (numpy arrays the caller owns)
// checked by name; named output blocks the kernel owns, handed out as read-only numpy views whose base
// is the kernel object; and the project's exceptions (control_core.errors) raised from C++.
#pragma once

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace control_core {

namespace py = pybind11;
using Index = Eigen::Index;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using In = Eigen::Ref<const RowMatrix>;     // an input matrix; a 1-D array is one column
using VecIn = Eigen::Ref<const Eigen::VectorXd>;  // an input vector, contiguous
using RowMap = Eigen::Map<const RowMatrix>;
using RowMapMut = Eigen::Map<RowMatrix>;

// control_core.errors.`type`(args...), raised: ConfigError(name, value, valid) for a value out of its
// range, ShapeError(name, got, expected) for an array of the wrong shape, type or layout.
template <typename... Args>
[[noreturn]] void raise(const char* type, Args&&... args) {
  const py::object error = py::module_::import("control_core.errors").attr(type)(std::forward<Args>(args)...);
  PyErr_SetObject(reinterpret_cast<PyObject*>(Py_TYPE(error.ptr())), error.ptr());
  throw py::error_already_set();
}

// The most actuated coordinates (the torque space) a kernel takes: its temporaries have this fixed
// capacity, so a tick allocates nothing (control_core.reference.MAX_N is the numpy kernels' copy).
constexpr int kMaxN = 16;

// A ConfigError unless 1 <= n <= kMaxN.
inline void check_actuated(const char* name, int n) {
  if (n < 1 || n > kMaxN) raise("ConfigError", name, n, "1.." + std::to_string(kMaxN));
}

// "(rows, cols)", "(rows,)" for a column; a negative size reads "any".
inline std::string shape_text(Index rows, Index cols) {
  const auto size = [](Index n) { return n < 0 ? std::string("any") : std::to_string(n); };
  return cols == 1 ? "(" + size(rows) + ",)" : "(" + size(rows) + ", " + size(cols) + ")";
}

// An argument's name for an error: `what`, or `what[index]` for an item of a sequence (the text is formed
// only when an error is raised: the checks run on every call of the 1 kHz path).
struct Name {
  Name(const char* what, Index index = -1) : what(what), index(index) {}  // NOLINT: implicit from a literal
  std::string text() const { return index < 0 ? what : std::string(what) + "[" + std::to_string(index) + "]"; }
  const char* what;
  Index index;
};

// `a` if it has rows x cols (a negative one: any; cols 1: a 1-D array or one column), else a ShapeError
// naming the argument.
template <typename Ref>
const Ref& shaped(const Ref& a, const Name& name, Index rows, Index cols) {
  if ((rows >= 0 && a.rows() != rows) || (cols >= 0 && a.cols() != cols)) {
    raise("ShapeError", name.text(), shape_text(a.rows(), a.cols()),
          "a float64 array of shape " + shape_text(rows, cols));
  }
  return a;
}

// obj's numpy array struct if it is a float64 numpy array of native byte order with every flag in
// `flags` (NPY_ARRAY_*) and at most 2 dimensions, else nullptr.
inline const py::detail::PyArray_Proxy* float64_array(py::handle obj, int flags) {
  if (!py::detail::npy_api::get().PyArray_Check_(obj.ptr())) return nullptr;
  const auto* a = py::detail::array_proxy(obj.ptr());
  const auto* d = py::detail::array_descriptor_proxy(a->descr);
  const bool fits = d->type_num == py::detail::npy_api::NPY_DOUBLE_ && d->byteorder != '>' &&
                    (a->flags & flags) == flags && (a->nd == 1 || a->nd == 2);
  return fits ? a : nullptr;
}

// An array argument as an Eigen reference `Ref` (In or VecIn): *arg. A C-contiguous aligned float64
// numpy array (what the 1 kHz path passes) is mapped in place; anything else goes through pybind11's
// Eigen caster, which copies it once to one. Why not that caster alone: it builds an empty numpy array
// for every argument it loads (its copy's holder), about 70 ns an argument: 2 us over the 30 arrays of a
// control step, 3 % of it.
template <typename Ref>
class Array {
 public:
  const Ref& operator*() const { return *ref_; }
  const Ref* operator->() const { return &*ref_; }

  // Whether obj was read (false: not array-like; pybind11 then refuses the call with a TypeError).
  bool load(py::handle obj, bool convert) {
    constexpr int kFlags = py::detail::npy_api::NPY_ARRAY_C_CONTIGUOUS_ | py::detail::npy_api::NPY_ARRAY_ALIGNED_;
    const auto* a = float64_array(obj, kFlags);
    if (a != nullptr && (a->nd == 1 || !Ref::IsVectorAtCompileTime)) {
      using Map = Eigen::Map<const typename Ref::PlainObject>;
      ref_.emplace(Map(reinterpret_cast<const double*>(a->data), a->dimensions[0], a->nd == 2 ? a->dimensions[1] : 1));
      return true;
    }
    caster_ = std::make_unique<py::detail::make_caster<Ref>>();
    if (!caster_->load(obj, convert)) return false;
    ref_.emplace(static_cast<Ref&>(*caster_));
    return true;
  }

 private:
  std::optional<Ref> ref_;
  std::unique_ptr<py::detail::make_caster<Ref>> caster_;  // holds the copy, when one was made
};

using Matrix = Array<In>;  // a matrix argument; a 1-D array is one column
using Vector = Array<VecIn>;  // a vector argument

// An array that arrives inside a sequence or tuple (a level's Jacobian), read as an argument is: valid
// while this object lives; anything not array-like or of the wrong shape is a ShapeError naming it.
template <typename Ref>
class Input {
 public:
  Input(py::handle obj, const Name& name, Index rows, Index cols) {
    if (!array_.load(obj, true)) {
      raise("ShapeError", name.text(), py::repr(py::type::handle_of(obj)).cast<std::string>(),
            "a float64 array of shape " + shape_text(rows, cols));
    }
    shaped(*array_, name, rows, cols);
  }
  const Ref& operator*() const { return *array_; }

 private:
  Array<Ref> array_;
};

// An output the caller owns: a writable, C-contiguous float64 numpy array of rows x cols (a negative
// one: any; cols 1: 1-D or one column), mapped in place; anything else is a ShapeError naming it.
inline RowMapMut output(py::handle obj, const Name& name, Index rows, Index cols) {
  constexpr int kFlags = py::detail::npy_api::NPY_ARRAY_C_CONTIGUOUS_ | py::detail::npy_api::NPY_ARRAY_ALIGNED_ |
                         py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  const auto* a = float64_array(obj, kFlags);
  const Index r = a == nullptr ? 0 : a->dimensions[0], c = a != nullptr && a->nd == 2 ? a->dimensions[1] : 1;
  const bool fits = a != nullptr && (a->nd == 2 || cols <= 1) && (rows < 0 || r == rows) && (cols < 0 || c == cols);
  if (!fits) {
    const std::string got = py::isinstance<py::array>(obj)
                                ? "array of dtype " + py::str(obj.attr("dtype")).cast<std::string>() + ", shape " +
                                      py::str(obj.attr("shape")).cast<std::string>() + ", flags " +
                                      py::str(obj.attr("flags")).cast<std::string>()
                                : py::repr(py::type::handle_of(obj)).cast<std::string>();
    raise("ShapeError", name.text(), got, "a writable C-contiguous float64 array of shape " + shape_text(rows, cols));
  }
  return RowMapMut(reinterpret_cast<double*>(a->data), r, c);
}

// Named outputs in one block of doubles that the kernel owns; Python reads them through views(). Slots
// are added once, before any view is taken (the block never moves after).
class Block {
 public:
  Index add(const std::string& name, Index rows, Index cols) {
    const Index offset = static_cast<Index>(data_.size());
    slots_[name] = Slot{offset, rows, cols};
    data_.resize(data_.size() + static_cast<size_t>(rows * cols), 0.0);
    return offset;
  }
  double* at(Index offset) { return data_.data() + offset; }
  RowMapMut view(Index offset, Index rows, Index cols) { return RowMapMut(at(offset), rows, cols); }
  RowMap view(Index offset, Index rows, Index cols) const { return RowMap(data_.data() + offset, rows, cols); }

  // {name: view}: read-only numpy arrays on the block, (rows, cols) for a matrix slot, (rows,) for a
  // column, whose base is `owner` (they keep it alive and show its last call's values).
  py::dict views(py::handle owner) const {
    py::dict out;
    const auto policy = py::return_value_policy::reference_internal;
    for (const auto& [name, s] : slots_) {
      const double* p = data_.data() + s.offset;
      out[py::str(name)] = s.cols == 1 ? py::cast(Eigen::Map<const Eigen::VectorXd>(p, s.rows), policy, owner)
                                       : py::cast(RowMap(p, s.rows, s.cols), policy, owner);
    }
    return out;
  }

 private:
  struct Slot {
    Index offset, rows, cols;
  };
  std::vector<double> data_;
  std::map<std::string, Slot> slots_;
};

// Binds a kernel type's `views` property (Block::views on its member `block`).
template <typename Kernel, typename Class>
void bind_views(Class& cls) {
  cls.def_property_readonly(
      "views", [](py::object self) { return self.cast<Kernel&>().block.views(self); },
      "{name: read-only numpy view of that output}: the views share the kernel's memory, so they show its "
      "last call's values (whoever keeps one across calls copies it) and keep the kernel alive");
}

}  // namespace control_core

namespace pybind11::detail {

// Matrix and Vector arguments (control_core::Array).
template <typename Ref>
struct type_caster<control_core::Array<Ref>> {
  PYBIND11_TYPE_CASTER(control_core::Array<Ref>, const_name("numpy.ndarray[float64]"));
  bool load(handle src, bool convert) { return value.load(src, convert); }
};

}  // namespace pybind11::detail
