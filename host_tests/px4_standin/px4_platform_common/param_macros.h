/* STAND-IN for PX4's platforms/common/include/px4_platform_common/param_macros.h (see ../README.md):
 * the helpers DEFINE_PARAMETERS uses. PX4 (@ 25ed6b67fb1174d88b4834076ec812c3fabd139d) spells out
 * APPLY1 .. APPLY-n by hand; this stand-in writes them for up to 32 parameters per class, with the
 * same names and meaning:
 *   APPLY_ALL(t, a, b, ...)  -> t(a) t(b) ...
 *   PAIR((Type) name)        -> Type name
 *   STRIP((Type) name)       -> name */
#pragma once

#define _PX4_REM(...) __VA_ARGS__
#define _PX4_EAT(...)
#define PAIR(x) _PX4_REM x
#define STRIP(x) _PX4_EAT x

#define APPLY0(t)
#define APPLY1(t, a) t(a)
#define APPLY2(t, a, ...) t(a) APPLY1(t, __VA_ARGS__)
#define APPLY3(t, a, ...) t(a) APPLY2(t, __VA_ARGS__)
#define APPLY4(t, a, ...) t(a) APPLY3(t, __VA_ARGS__)
#define APPLY5(t, a, ...) t(a) APPLY4(t, __VA_ARGS__)
#define APPLY6(t, a, ...) t(a) APPLY5(t, __VA_ARGS__)
#define APPLY7(t, a, ...) t(a) APPLY6(t, __VA_ARGS__)
#define APPLY8(t, a, ...) t(a) APPLY7(t, __VA_ARGS__)
#define APPLY9(t, a, ...) t(a) APPLY8(t, __VA_ARGS__)
#define APPLY10(t, a, ...) t(a) APPLY9(t, __VA_ARGS__)
#define APPLY11(t, a, ...) t(a) APPLY10(t, __VA_ARGS__)
#define APPLY12(t, a, ...) t(a) APPLY11(t, __VA_ARGS__)
#define APPLY13(t, a, ...) t(a) APPLY12(t, __VA_ARGS__)
#define APPLY14(t, a, ...) t(a) APPLY13(t, __VA_ARGS__)
#define APPLY15(t, a, ...) t(a) APPLY14(t, __VA_ARGS__)
#define APPLY16(t, a, ...) t(a) APPLY15(t, __VA_ARGS__)
#define APPLY17(t, a, ...) t(a) APPLY16(t, __VA_ARGS__)
#define APPLY18(t, a, ...) t(a) APPLY17(t, __VA_ARGS__)
#define APPLY19(t, a, ...) t(a) APPLY18(t, __VA_ARGS__)
#define APPLY20(t, a, ...) t(a) APPLY19(t, __VA_ARGS__)
#define APPLY21(t, a, ...) t(a) APPLY20(t, __VA_ARGS__)
#define APPLY22(t, a, ...) t(a) APPLY21(t, __VA_ARGS__)
#define APPLY23(t, a, ...) t(a) APPLY22(t, __VA_ARGS__)
#define APPLY24(t, a, ...) t(a) APPLY23(t, __VA_ARGS__)
#define APPLY25(t, a, ...) t(a) APPLY24(t, __VA_ARGS__)
#define APPLY26(t, a, ...) t(a) APPLY25(t, __VA_ARGS__)
#define APPLY27(t, a, ...) t(a) APPLY26(t, __VA_ARGS__)
#define APPLY28(t, a, ...) t(a) APPLY27(t, __VA_ARGS__)
#define APPLY29(t, a, ...) t(a) APPLY28(t, __VA_ARGS__)
#define APPLY30(t, a, ...) t(a) APPLY29(t, __VA_ARGS__)
#define APPLY31(t, a, ...) t(a) APPLY30(t, __VA_ARGS__)
#define APPLY32(t, a, ...) t(a) APPLY31(t, __VA_ARGS__)

#define _PX4_NUM_ARGS(...) _PX4_NUM_ARGS_H(__VA_ARGS__, 32, 31, 30, 29, 28, 27, 26, 25, 24, 23, 22, 21, 20, 19, \
		18, 17, 16, 15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0)
#define _PX4_NUM_ARGS_H(_1, _2, _3, _4, _5, _6, _7, _8, _9, _10, _11, _12, _13, _14, _15, _16, _17, _18, _19, _20, \
		_21, _22, _23, _24, _25, _26, _27, _28, _29, _30, _31, _32, N, ...) N
#define _PX4_APPLY_N(t, n, ...) _PX4_APPLY_N_H(t, n, __VA_ARGS__)
#define _PX4_APPLY_N_H(t, n, ...) APPLY##n(t, __VA_ARGS__)
#define APPLY_ALL(t, ...) _PX4_APPLY_N(t, _PX4_NUM_ARGS(__VA_ARGS__), __VA_ARGS__)
