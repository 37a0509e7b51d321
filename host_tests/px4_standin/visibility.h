/*
 * Stand-in for PX4's src/include/visibility.h (PX4/PX4-Autopilot@1304f3aaf21d), which PX4's build
 * includes ahead of every unit (-include visibility.h, cmake/px4_add_common_flags.cmake; `python -m
 * codegen px4-build` does the same; the stand-in's headers also include it).  Written for this
 * project; not PX4's file.  What it keeps of
 * the original's effect on a module:
 *   - __EXPORT / __PRIVATE (symbol visibility) and __BEGIN_DECLS / __END_DECLS;
 *   - on POSIX the headers PX4 includes first (stdlib.h, time.h, pthread.h, unistd.h), so that a
 *     name of the module that collides with them fails here as it would in PX4;
 *   - on NuttX getenv, setenv and putenv poisoned (NuttX clears a task's environment).
 */
#pragma once

#undef __EXPORT
#define __EXPORT __attribute__((visibility("default")))
#undef __PRIVATE
#define __PRIVATE __attribute__((visibility("hidden")))

#ifndef __BEGIN_DECLS
#ifdef __cplusplus
#define __BEGIN_DECLS extern "C" {
#define __END_DECLS }
#else
#define __BEGIN_DECLS
#define __END_DECLS
#endif
#endif

#include <stdlib.h>
#include <time.h>

#if defined(__PX4_NUTTX)
#pragma GCC poison getenv setenv putenv
#else
#include <pthread.h>
#include <unistd.h>
#endif
