/* STAND-IN for PX4's src/lib/parameters/param.h (see ../README.md): the C API of the parameter
 * store, declared as PX4-Autopilot's src/lib/parameters/param.h @ e997a5f384ab3e36a689a41881961c0b6f3839b0
 * declares it (types, handles, the functions below, param_info_s, the C++ param_get overloads).
 * Implemented by params/param_store.cpp. Left out (no storage backend here): param_export/import/
 * load, the default-file functions, param_foreach, param_hash_check, autosave, param_reset_excludes
 * and param_reset_specific. */
#ifndef _SYSTEMLIB_PARAM_PARAM_H
#define _SYSTEMLIB_PARAM_PARAM_H

#include <stdint.h>
#include <stdbool.h>
#include <stddef.h>
#include <sys/types.h>

#ifndef __EXPORT
#define __EXPORT __attribute__((visibility("default")))
#endif

#ifndef __BEGIN_DECLS
# if defined(__cplusplus)
#  define __BEGIN_DECLS extern "C" {
#  define __END_DECLS }
# else
#  define __BEGIN_DECLS
#  define __END_DECLS
# endif
#endif

__BEGIN_DECLS

/**
 * Parameter types.
 */
#define PARAM_TYPE_UNKNOWN		0
#define PARAM_TYPE_INT32		1
#define PARAM_TYPE_FLOAT		2

typedef uint8_t param_type_t;

/**
 * Parameter handle: an offset into the (sorted) parameter table.
 */
typedef uint16_t	param_t;

/**
 * Handle returned when a parameter cannot be found.
 */
#define PARAM_INVALID	((uint16_t)0xffff)

/** Initialize the param backend (the stand-in's store needs no call; defaults are set statically). */
__EXPORT void		param_init(void);

/** Look up a parameter by name (and mark it used); PARAM_INVALID if there is none. */
__EXPORT param_t	param_find(const char *name);

/** Look up a parameter by name without marking it used. */
__EXPORT param_t	param_find_no_notification(const char *name);

/** The total number of parameters. */
__EXPORT unsigned	param_count(void);

/** The number of parameters in use. */
__EXPORT unsigned	param_count_used(void);

/** Whether a parameter has been found, read (by a Param) or written. */
__EXPORT bool		param_used(param_t param);

/** The parameter of an index 0 .. param_count()-1, PARAM_INVALID beyond. */
__EXPORT param_t	param_for_index(unsigned index);

/** The index of a parameter, -1 if the handle is invalid. */
__EXPORT int		param_get_index(param_t param);

/** The name of a parameter, NULL if the handle is invalid. */
__EXPORT const char	*param_name(param_t param);

/** Whether the parameter is volatile (the stand-in has none). */
__EXPORT bool		param_is_volatile(param_t param);

/** Whether the parameter's value equals its default. */
__EXPORT bool		param_value_is_default(param_t param);

/** The type of a parameter, PARAM_TYPE_UNKNOWN if the handle is invalid. */
__EXPORT param_type_t	param_type(param_t param);

/** The size of a parameter's value (4), 0 if the handle is invalid. */
__EXPORT size_t		param_size(param_t param);

/** Copy the value of a parameter to val (4 bytes); zero on success. */
__EXPORT int		param_get(param_t param, void *val);

/** Copy the default value of a parameter; zero on success. */
__EXPORT int		param_get_default_value(param_t param, void *default_val);

/** Set the value of a parameter and, if it changed, publish parameter_update; zero on success. */
__EXPORT int		param_set(param_t param, const void *val);

/** Mark a parameter as used. */
__EXPORT void		param_set_used(param_t param);

/** Set the value of a parameter without publishing parameter_update; zero on success. */
__EXPORT int		param_set_no_notification(param_t param, const void *val);

/** Publish parameter_update (e.g. after several param_set_no_notification() calls). */
__EXPORT void		param_notify_changes(void);

/** Reset a parameter to its default (publishing parameter_update if it changed); zero on success. */
__EXPORT int		param_reset(param_t param);

/** Reset a parameter to its default without publishing; zero on success. */
__EXPORT int		param_reset_no_notification(param_t param);

/** Reset all parameters to their defaults (and publish parameter_update). */
__EXPORT void		param_reset_all(void);

/**
 * Parameter value union.
 */
union param_value_u {
	void		*p;
	int32_t		i;
	float		f;
};

/**
 * Static parameter definition structure (the generated px4::parameters[] table).
 */
struct param_info_s {
	const char *name;
	union param_value_u val;
};

__END_DECLS

#if defined(__cplusplus) && !defined(PARAM_IMPLEMENTATION)
// param is a C-interface. This means there is no overloading, and thus no type-safety for param_get().
// So for C++ code param_get() is redefined to inlined overloaded versions (as PX4 does; PX4's runtime
// type check that logs a mismatch is left out here).
static inline int param_get_cplusplus(param_t param, float *val)
{
	return param_get(param, (void *)val);
}
static inline int param_get_cplusplus(param_t param, int32_t *val)
{
	return param_get(param, (void *)val);
}

#define param_get(param, val) param_get_cplusplus(param, val)

#endif /* __cplusplus */

#endif
