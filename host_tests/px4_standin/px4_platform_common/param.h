/* STAND-IN for PX4's platforms/common/include/px4_platform_common/param.h (see ../README.md): the C++
 * parameter classes, declared as PX4-Autopilot's file @ f23740a3c5a992e3c84b2e24156067de6d3fad76
 * declares them: Param<T, px4::params p> specialised for float, int32_t and bool (and the external
 * float & / int32_t & versions), each with a static_assert on the parameter's type in the generated
 * px4::parameters_type[] table, the aliases ParamFloat / ParamInt / ParamBool / ParamExtFloat /
 * ParamExtInt inside do_not_explicitly_use_this_namespace, DEFINE_PARAMETERS and
 * DEFINE_PARAMETERS_CUSTOM_PARENT generating updateParamsImpl(), and the global ParamInt /
 * ParamFloat templates that refuse direct use. A boolean parameter is stored as INT32 (PX4's
 * Tools/module_config/generate_params.py maps boolean to PARAM_DEFINE_INT32), so ParamBool checks for
 * PARAM_TYPE_INT32, as in PX4's file @ 082a48a0b6536295054a44b7932598770a3db678.
 *
 * Each Param loads itself (constructor: param_set_used + update; updateParamsImpl: update() of every
 * parameter). PX4's newest version of the file (@ 082a48a0) loads the parameters of a class from a
 * table instead (to save flash); the behaviour a module sees is the same. */
#pragma once

#include "param_macros.h"
#include <float.h>
#include <math.h>

#include <parameters/px4_parameters.hpp>

/** The handle of a parameter (its index in the sorted table) from its enum value. */
inline static param_t param_handle(px4::params p)
{
	return (param_t)p;
}


#define _DEFINE_SINGLE_PARAMETER(x) \
	do_not_explicitly_use_this_namespace::PAIR(x);

#define _CALL_UPDATE(x) \
	STRIP(x).update();

// updateParamsImpl() re-reads every parameter of the list; 'final' turns a second DEFINE_PARAMETERS in a
// derived class into a compile error (such trees need DEFINE_PARAMETERS_CUSTOM_PARENT)
#define _DEFINE_PARAMETER_UPDATE_METHOD(...) \
	protected: \
	void updateParamsImpl() final { \
		APPLY_ALL(_CALL_UPDATE, __VA_ARGS__) \
	} \
	private:

// DEFINE_PARAMETERS((ParamFloat<px4::params::X>) _param_x, ...): one member per parameter, plus
// updateParamsImpl().
#if defined(__CPPCHECK__)
// cppcheck's preprocessor cannot rescan PX4's STRIP/PAIR trick (a macro name followed by the
// parenthesized type an argument carries): for its analysis only, the update method alone (the
// compilers and clang-tidy see the real definition).
#define DEFINE_PARAMETERS(...) \
	protected: \
	void updateParamsImpl() final {} \
	private:
#else
#define DEFINE_PARAMETERS(...) \
	APPLY_ALL(_DEFINE_SINGLE_PARAMETER, __VA_ARGS__) \
	_DEFINE_PARAMETER_UPDATE_METHOD(__VA_ARGS__)
#endif


#define _DEFINE_PARAMETER_UPDATE_METHOD_CUSTOM_PARENT(parent_class, ...) \
	protected: \
	void updateParamsImpl() override { \
		parent_class::updateParamsImpl(); \
		APPLY_ALL(_CALL_UPDATE, __VA_ARGS__) \
	} \
	private:

#define DEFINE_PARAMETERS_CUSTOM_PARENT(parent_class, ...) \
	APPLY_ALL(_DEFINE_SINGLE_PARAMETER, __VA_ARGS__) \
	_DEFINE_PARAMETER_UPDATE_METHOD_CUSTOM_PARENT(parent_class, __VA_ARGS__)


// The members DEFINE_PARAMETERS declares live here (PX4's namespace name): modules name them only
// through the macro, which also calls their update().
namespace do_not_explicitly_use_this_namespace
{

template<typename T, px4::params p>
class Param
{
};

template<px4::params p>
class Param<float, p>
{
public:
	// the parameter's type in the generated table must match
	static_assert(px4::parameters_type[(int)p] == PARAM_TYPE_FLOAT, "parameter type must be float");

	Param()
	{
		param_set_used(handle());
		update();
	}

	float get() const { return _val; }

	const float &reference() const { return _val; }

	bool commit() const { return param_set(handle(), &_val) == 0; }

	bool commit_no_notification() const { return param_set_no_notification(handle(), &_val) == 0; }

	bool commit_no_notification(float val)
	{
		if (fabsf(val - _val) > FLT_EPSILON) {
			set(val);
			commit_no_notification();
			return true;
		}

		return false;
	}

	void set(float val) { _val = val; }

	void reset()
	{
		param_reset_no_notification(handle());
		update();
	}

	bool update() { return param_get(handle(), &_val) == 0; }

	param_t handle() const { return param_handle(p); }
private:
	float _val{0.f};
};

// external version
template<px4::params p>
class Param<float &, p>
{
public:
	// the parameter's type in the generated table must match
	static_assert(px4::parameters_type[(int)p] == PARAM_TYPE_FLOAT, "parameter type must be float");

	Param(float &external_val)
		: _val(external_val)
	{
		param_set_used(handle());
		update();
	}

	float get() const { return _val; }

	const float &reference() const { return _val; }

	bool commit() const { return param_set(handle(), &_val) == 0; }

	bool commit_no_notification() const { return param_set_no_notification(handle(), &_val) == 0; }

	bool commit_no_notification(float val)
	{
		if (fabsf(val - _val) > FLT_EPSILON) {
			set(val);
			commit_no_notification();
			return true;
		}

		return false;
	}

	void set(float val) { _val = val; }

	void reset()
	{
		param_reset_no_notification(handle());
		update();
	}

	bool update() { return param_get(handle(), &_val) == 0; }

	param_t handle() const { return param_handle(p); }
private:
	float &_val;
};

template<px4::params p>
class Param<int32_t, p>
{
public:
	// the parameter's type in the generated table must match
	static_assert(px4::parameters_type[(int)p] == PARAM_TYPE_INT32, "parameter type must be int32_t");

	Param()
	{
		param_set_used(handle());
		update();
	}

	int32_t get() const { return _val; }

	const int32_t &reference() const { return _val; }

	bool commit() const { return param_set(handle(), &_val) == 0; }

	bool commit_no_notification() const { return param_set_no_notification(handle(), &_val) == 0; }

	bool commit_no_notification(int32_t val)
	{
		if (val != _val) {
			set(val);
			commit_no_notification();
			return true;
		}

		return false;
	}

	void set(int32_t val) { _val = val; }

	void reset()
	{
		param_reset_no_notification(handle());
		update();
	}

	bool update() { return param_get(handle(), &_val) == 0; }

	param_t handle() const { return param_handle(p); }
private:
	int32_t _val{0};
};

// external version
template<px4::params p>
class Param<int32_t &, p>
{
public:
	// the parameter's type in the generated table must match
	static_assert(px4::parameters_type[(int)p] == PARAM_TYPE_INT32, "parameter type must be int32_t");

	Param(int32_t &external_val)
		: _val(external_val)
	{
		param_set_used(handle());
		update();
	}

	int32_t get() const { return _val; }

	const int32_t &reference() const { return _val; }

	bool commit() const { return param_set(handle(), &_val) == 0; }

	bool commit_no_notification() const { return param_set_no_notification(handle(), &_val) == 0; }

	bool commit_no_notification(int32_t val)
	{
		if (val != _val) {
			set(val);
			commit_no_notification();
			return true;
		}

		return false;
	}

	void set(int32_t val) { _val = val; }

	void reset()
	{
		param_reset_no_notification(handle());
		update();
	}

	bool update() { return param_get(handle(), &_val) == 0; }

	param_t handle() const { return param_handle(p); }
private:
	int32_t &_val;
};

template<px4::params p>
class Param<bool, p>
{
public:
	// the parameter's type in the generated table must match
	static_assert(px4::parameters_type[(int)p] == PARAM_TYPE_INT32, "parameter type must be int32_t");

	// cppcheck-suppress uninitMemberVar ; cppcheck 2.10 mixes up the specializations' _val (one is a reference)
	Param() : _val(false)
	{
		param_set_used(handle());
		update();
	}

	bool get() const { return _val; }

	const bool &reference() const { return _val; }

	bool commit() const
	{
		int32_t value_int = (int32_t)_val;
		return param_set(handle(), &value_int) == 0;
	}

	bool commit_no_notification() const
	{
		int32_t value_int = (int32_t)_val;
		return param_set_no_notification(handle(), &value_int) == 0;
	}

	bool commit_no_notification(bool val)
	{
		if (val != _val) {
			set(val);
			commit_no_notification();
			return true;
		}

		return false;
	}

	void set(bool val) { _val = val; }

	void reset()
	{
		param_reset_no_notification(handle());
		update();
	}

	bool update()
	{
		int32_t value_int;
		int ret = param_get(handle(), &value_int);

		if (ret == 0) {
			_val = value_int != 0;
			return true;
		}

		return false;
	}

	param_t handle() const { return param_handle(p); }
private:
	bool _val{false};
};

template <px4::params p>
using ParamFloat = Param<float, p>;

template <px4::params p>
using ParamInt = Param<int32_t, p>;

template <px4::params p>
using ParamExtFloat = Param<float &, p>;

template <px4::params p>
using ParamExtInt = Param<int32_t &, p>;

template <px4::params p>
using ParamBool = Param<bool, p>;

} /* namespace do_not_explicitly_use_this_namespace */


// Outside DEFINE_PARAMETERS, ParamInt / ParamFloat do not compile (as in PX4)
template<px4::params p>
class ParamInt
{
	static_assert((int)p &&false, "Do not use this class directly, use the DEFINE_PARAMETERS macro instead");
};
template<px4::params p>
class ParamFloat
{
	static_assert((int)p &&false, "Do not use this class directly, use the DEFINE_PARAMETERS macro instead");
};
