// What the compiled modules of control_core share: float64 buffers from Python, refused with a
// TypeError naming the argument when their type or shape is wrong, and row-major Eigen maps of them.
#pragma once

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <Eigen/Core>
#include <cstdio>
#include <map>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

namespace control_core {

using RowMap = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;
using RowMapMut = Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

// A double for an error message: PyErr_Format has no float conversions (pass it with %s).
inline std::string number(double x) {
  char text[32];
  std::snprintf(text, sizeof text, "%.17g", x);
  return text;
}

// A float64 array of the expected shape (rows, cols; a negative one: any), or a TypeError naming `what`.
// A 1-D array is one column.
// Inputs may be strided (a column of a matrix): they are copied to contiguous memory then, which the
// 1 kHz path avoids by passing contiguous arrays. Outputs (writable) must be C-contiguous.
class Buffer {
 public:
  Buffer() { view_.obj = nullptr; }
  ~Buffer() {
    if (view_.obj != nullptr) PyBuffer_Release(&view_);
  }
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;

  bool get(PyObject* obj, const char* what, Py_ssize_t rows, Py_ssize_t cols, bool writable) {
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &view_, flags) != 0) {
      PyErr_Format(PyExc_TypeError, "%s: a%s float64 array is required", what, writable ? " writable" : "");
      return false;
    }
    bool is_double = view_.itemsize == 8 && view_.format != nullptr &&
                     (std::string_view(view_.format) == "d" || std::string_view(view_.format) == "<d" ||
                      std::string_view(view_.format) == "=d");
    Py_ssize_t r = view_.ndim >= 1 ? view_.shape[0] : 1;
    Py_ssize_t c = view_.ndim == 2 ? view_.shape[1] : 1;
    bool shape_ok = (view_.ndim == 2 || (view_.ndim == 1 && cols <= 1)) && (rows < 0 || r == rows) &&
                    (cols < 0 || c == cols);
    if (!is_double || !shape_ok) {
      PyErr_Format(PyExc_TypeError, "%s: a float64 array of shape (%zd, %zd) is required, got format %s ndim %d", what,
                   rows < 0 ? r : rows, cols < 0 ? c : cols, view_.format ? view_.format : "?", view_.ndim);
      return false;
    }
    rows_ = r;
    cols_ = c;
    data_ = static_cast<double*>(view_.buf);
    if (!PyBuffer_IsContiguous(&view_, 'C')) {
      if (writable) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous writable float64 array is required", what);
        return false;
      }
      copy_.resize(static_cast<size_t>(r * c));
      if (PyBuffer_ToContiguous(copy_.data(), &view_, view_.len, 'C') != 0) return false;
      data_ = copy_.data();
    }
    return true;
  }
  double* data() const { return data_; }
  Py_ssize_t rows() const { return rows_; }
  Py_ssize_t cols() const { return cols_; }

 private:
  Py_buffer view_;
  Py_ssize_t rows_ = 0, cols_ = 0;
  double* data_ = nullptr;
  std::vector<double> copy_;
};

// Named outputs in one block of doubles, which Python reads through numpy views (np.frombuffer on the
// owning object, then a slice per name): the owner exports it read-only by the buffer protocol, so the
// views keep the owner alive and cannot write. Slots are added once, before any view is taken.
class Block {
 public:
  struct Slot {
    Py_ssize_t offset, rows, cols;
  };

  Py_ssize_t add(const std::string& name, Py_ssize_t rows, Py_ssize_t cols) {
    const Py_ssize_t offset = static_cast<Py_ssize_t>(data_.size());
    slots_[name] = Slot{offset, rows, cols};
    data_.resize(data_.size() + rows * cols, 0.0);
    return offset;
  }
  double* at(Py_ssize_t offset) { return data_.data() + offset; }
  RowMapMut view(Py_ssize_t offset, Py_ssize_t rows, Py_ssize_t cols) { return RowMapMut(at(offset), rows, cols); }

  // {name: (offset, rows, cols)}, or nullptr with the Python error set.
  PyObject* layout() const {
    PyObject* dict = PyDict_New();
    if (dict == nullptr) return nullptr;
    for (const auto& [name, slot] : slots_) {
      PyObject* value = Py_BuildValue("(nnn)", slot.offset, slot.rows, slot.cols);
      if (value == nullptr || PyDict_SetItemString(dict, name.c_str(), value) < 0) {
        Py_XDECREF(value);
        Py_DECREF(dict);
        return nullptr;
      }
      Py_DECREF(value);
    }
    return dict;
  }

  int export_to(PyObject* owner, Py_buffer* view, int flags) {
    return PyBuffer_FillInfo(view, owner, data_.data(), static_cast<Py_ssize_t>(data_.size() * sizeof(double)), 1,
                             flags);
  }

 private:
  std::vector<double> data_;
  std::map<std::string, Slot> slots_;
};

// What every kernel type shares, for a Python object with an `impl` pointer (nullptr until __init__ has
// run) to a struct holding a Block named `block`: one definition each instead of one per type.

// The object's impl, or nullptr with a RuntimeError naming the type.
template <typename Object>
auto impl_of(Object* self) -> decltype(self->impl) {
  if (self->impl == nullptr) PyErr_Format(PyExc_RuntimeError, "%s was not initialised", Py_TYPE(self)->tp_name);
  return self->impl;
}

// Whether __init__ may run: false, with a RuntimeError naming the type, when it already has (an impl is
// built once: views of its block may be alive).
template <typename Object>
bool first_init(Object* self) {
  if (self->impl == nullptr) return true;
  PyErr_Format(PyExc_RuntimeError, "%s is initialised once", Py_TYPE(self)->tp_name);
  return false;
}

template <typename Object>
void dealloc(Object* self) {
  delete self->impl;
  Py_TYPE(self)->tp_free(reinterpret_cast<PyObject*>(self));
}

template <typename Object>
PyObject* block_layout(Object* self, void*) {
  auto* impl = impl_of(self);
  return impl == nullptr ? nullptr : impl->block.layout();
}

// The block, read-only: Python reads it through numpy views (control_core.kernel_views).
template <typename Object>
int block_getbuffer(Object* self, Py_buffer* view, int flags) {
  auto* impl = impl_of(self);
  if (impl == nullptr) {
    view->obj = nullptr;
    return -1;
  }
  return impl->block.export_to(reinterpret_cast<PyObject*>(self), view, flags);
}

template <typename Object>
PyBufferProcs block_buffer = {reinterpret_cast<getbufferproc>(block_getbuffer<Object>), nullptr};

template <typename Object>
PyGetSetDef block_getset[] = {
    {"layout", reinterpret_cast<getter>(block_layout<Object>), nullptr,
     "{name: (offset, rows, cols)}: where each output lies in the block of doubles", nullptr},
    {nullptr, nullptr, nullptr, nullptr, nullptr}};

template <typename T, typename = void>
struct has_impl : std::false_type {};
template <typename T>
struct has_impl<T, std::void_t<decltype(std::declval<T>().impl)>> : std::true_type {};

// The slots every kernel type sets. An Object with an `impl` pointer has it deleted with the object; one
// whose members are inline keeps the default deallocation.
template <typename Object>
void define_type(PyTypeObject* type, const char* name, const char* doc, int (*init)(Object*, PyObject*, PyObject*),
                 PyMethodDef* methods) {
  type->tp_name = name;
  type->tp_basicsize = sizeof(Object);
  type->tp_flags = Py_TPFLAGS_DEFAULT;
  type->tp_doc = doc;
  type->tp_new = PyType_GenericNew;
  type->tp_init = reinterpret_cast<initproc>(init);
  type->tp_methods = methods;
  if constexpr (has_impl<Object>::value) type->tp_dealloc = reinterpret_cast<destructor>(dealloc<Object>);
}

// A type that exports its Block (block_getset's layout, block_buffer's read-only buffer).
template <typename Object>
void export_block(PyTypeObject* type) {
  type->tp_getset = block_getset<Object>;
  type->tp_as_buffer = &block_buffer<Object>;
}

// `type` (readied first) into module `m` under `name`: 0, or -1 with the Python error set.
inline int add_type(PyObject* m, PyTypeObject* type, const char* name) {
  if (PyType_Ready(type) < 0) return -1;
  Py_INCREF(type);
  if (PyModule_AddObject(m, name, reinterpret_cast<PyObject*>(type)) < 0) {
    Py_DECREF(type);
    return -1;
  }
  return 0;
}

// A module holding `type` under `name`, or nullptr with the Python error set.
inline PyObject* module_with_type(PyModuleDef* def, PyTypeObject* type, const char* name) {
  PyObject* m = PyModule_Create(def);
  if (m != nullptr && add_type(m, type, name) < 0) Py_CLEAR(m);
  return m;
}

}  // namespace control_core
