// What the compiled modules of control_core share on pybind11: array inputs through its Eigen caster
// (Eigen references: a C-contiguous float64 array is read in place, anything else array-like is copied
// once to one) with their shapes checked by name; in-place outputs (numpy arrays the caller owns)
// checked by name; named output blocks the kernel owns, handed out as read-only numpy views whose base
// is the kernel object; and the project's exceptions (control_core.errors) raised from C++.
#pragma once

#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Core>
#include <cstdio>
#include <map>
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

// "(rows, cols)", "(rows,)" for a column; a negative size reads "any".
inline std::string shape_text(Index rows, Index cols) {
  const auto size = [](Index n) { return n < 0 ? std::string("any") : std::to_string(n); };
  return cols == 1 ? "(" + size(rows) + ",)" : "(" + size(rows) + ", " + size(cols) + ")";
}

// `a` if it has rows x cols (a negative one: any; cols 1: a 1-D array or one column), else a ShapeError
// naming the argument.
template <typename Ref>
const Ref& shaped(const Ref& a, const std::string& name, Index rows, Index cols) {
  if ((rows >= 0 && a.rows() != rows) || (cols >= 0 && a.cols() != cols)) {
    raise("ShapeError", name, shape_text(a.rows(), a.cols()), "a float64 array of shape " + shape_text(rows, cols));
  }
  return a;
}

// An array input that arrives inside a sequence or tuple (a level's Jacobian), read by the same caster as
// the arguments (Ref: In or VecIn): valid while this object lives.
template <typename Ref>
class Input {
 public:
  Input(py::handle obj, const std::string& name, Index rows, Index cols) {
    if (!caster_.load(obj, true)) {
      raise("ShapeError", name, py::repr(py::type::handle_of(obj)).cast<std::string>(),
            "a float64 array of shape " + shape_text(rows, cols));
    }
    shaped(**this, name, rows, cols);
  }
  const Ref& operator*() { return static_cast<Ref&>(caster_); }

 private:
  py::detail::make_caster<Ref> caster_;
};

// An output the caller owns: a writable, C-contiguous float64 numpy array of rows x cols (a negative
// one: any; cols 1: 1-D or one column), mapped in place; anything else is a ShapeError naming it.
inline RowMapMut output(py::handle obj, const std::string& name, Index rows, Index cols) {
  const std::string expected = "a writable C-contiguous float64 array of shape " + shape_text(rows, cols);
  if (!py::isinstance<py::array_t<double>>(obj)) {
    raise("ShapeError", name, py::repr(py::type::handle_of(obj)).cast<std::string>(), expected);
  }
  auto a = py::reinterpret_borrow<py::array>(obj);
  const Index r = a.ndim() >= 1 ? a.shape(0) : 1, c = a.ndim() == 2 ? a.shape(1) : 1;
  const bool fits = (a.ndim() == 2 || (a.ndim() == 1 && cols <= 1)) && (rows < 0 || r == rows) &&
                    (cols < 0 || c == cols);
  if (!fits || !a.writeable() || !(a.flags() & py::array::c_style)) {
    const std::string got = std::string(a.writeable() ? "" : "read-only ") +
                            ((a.flags() & py::array::c_style) ? "" : "non-contiguous ") + "array of shape " +
                            py::str(a.attr("shape")).cast<std::string>();
    raise("ShapeError", name, got, expected);
  }
  return RowMapMut(static_cast<double*>(a.mutable_data()), r, c);
}

// A double for an error's value.
inline std::string number(double x) {
  char text[32];
  std::snprintf(text, sizeof text, "%.17g", x);
  return text;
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
