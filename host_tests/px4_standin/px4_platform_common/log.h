/*
 * px4_platform_common/log.h: the default-build (not DEBUG/TRACE/RELEASE) POSIX variant of PX4 main
 * (platforms/common/include/px4_platform_common/log.h@1370cc0d7410409cc49f250f88952fd5ce00f4d6):
 * PX4_INFO/WARN/ERR/PANIC go through px4_log_modulename(level, MODULE_NAME, ...), PX4_INFO_RAW
 * through px4_log_raw, PX4_DEBUG is compiled out. MODULE_NAME comes from the build, as
 * px4_add_module defines it (-DMODULE_NAME="<main>"). The stand-in's implementation
 * (runtime/log.cpp) writes "LEVEL [module] message" lines to stderr and to a capture buffer the
 * simulation can read (px4_standin_log_take). Written for this project, not PX4 code.
 */
#pragma once

#define _PX4_LOG_LEVEL_DEBUG 0
#define _PX4_LOG_LEVEL_INFO 1
#define _PX4_LOG_LEVEL_WARN 2
#define _PX4_LOG_LEVEL_ERROR 3
#define _PX4_LOG_LEVEL_PANIC 4

#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdarg.h>

#include <px4_platform_common/defines.h>

/* silences unused-variable warnings of compiled-out messages */
static inline void do_nothing(int level, ...)
{
	(void)level;
}

__BEGIN_DECLS
__EXPORT extern const char *__px4_log_level_str[_PX4_LOG_LEVEL_PANIC + 1];
__EXPORT void px4_log_initialize(void);
__EXPORT void px4_log_modulename(int level, const char *moduleName, const char *fmt, ...)
__attribute__((format(printf, 3, 4)));
__EXPORT void px4_log_raw(int level, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
__END_DECLS

#if __GNUC__
#pragma GCC diagnostic ignored "-Wformat-zero-length"
#endif

#define __px4_log_omit(level, FMT, ...) do_nothing(level, ##__VA_ARGS__)
#define __px4_log_modulename(level, fmt, ...) \
	do { \
		px4_log_modulename(level, MODULE_NAME, fmt, ##__VA_ARGS__); \
	} while (0)
#define __px4_log_raw(level, fmt, ...) \
	do { \
		px4_log_raw(level, fmt, ##__VA_ARGS__); \
	} while (0)

#define PX4_INFO(FMT, ...) __px4_log_modulename(_PX4_LOG_LEVEL_INFO, FMT, ##__VA_ARGS__)
#define PX4_INFO_RAW(FMT, ...) __px4_log_raw(_PX4_LOG_LEVEL_INFO, FMT, ##__VA_ARGS__)
#define PX4_PANIC(FMT, ...) __px4_log_modulename(_PX4_LOG_LEVEL_PANIC, FMT, ##__VA_ARGS__)
#define PX4_ERR(FMT, ...) __px4_log_modulename(_PX4_LOG_LEVEL_ERROR, FMT, ##__VA_ARGS__)
#define PX4_WARN(FMT, ...) __px4_log_modulename(_PX4_LOG_LEVEL_WARN, FMT, ##__VA_ARGS__)
#define PX4_DEBUG(FMT, ...) __px4_log_omit(_PX4_LOG_LEVEL_DEBUG, FMT, ##__VA_ARGS__)
