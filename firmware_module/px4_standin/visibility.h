/*
 * Stand-in for PX4's src/include/visibility.h (PX4 force-includes it with the compiler's -include;
 * the stand-in's headers include it explicitly). Written for this project, not PX4 code.
 */
#pragma once

#include <sys/cdefs.h> /* __BEGIN_DECLS / __END_DECLS (glibc) */

#ifndef __EXPORT
#define __EXPORT __attribute__((visibility("default")))
#endif

#ifndef __BEGIN_DECLS
#ifdef __cplusplus
#define __BEGIN_DECLS extern "C" {
#define __END_DECLS }
#else
#define __BEGIN_DECLS
#define __END_DECLS
#endif
#endif
