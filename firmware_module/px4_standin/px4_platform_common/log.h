/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
extern "C" void px4_log_stub(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
#define PX4_INFO(...) px4_log_stub(__VA_ARGS__)
#define PX4_WARN(...) px4_log_stub(__VA_ARGS__)
#define PX4_ERR(...) px4_log_stub(__VA_ARGS__)
