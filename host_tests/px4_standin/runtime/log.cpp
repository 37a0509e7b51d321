/*
 * PX4_INFO / PX4_WARN / PX4_ERR / PX4_INFO_RAW output: "LEVEL [module] message" lines (PX4's
 * default POSIX format without colours), to stderr (unless px4_standin_log_echo(0)) and to a
 * capture buffer (px4_standin_log_take). Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "log"
#endif

#include "internal.hpp"

#include <px4_platform_common/log.h>
#include <sim/px4_standin_sim.h>

#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <string>

const char *__px4_log_level_str[_PX4_LOG_LEVEL_PANIC + 1] = {"DEBUG", "INFO", "WARN", "ERROR", "PANIC"};

namespace
{

constexpr size_t kCaptureMax = 1u << 20; // [B] captured text kept between takes (the oldest dropped beyond)

struct Log {
	std::mutex mtx;
	std::string captured;
	bool echo{true};
};

Log &logger()
{
	static Log *l = new Log();
	return *l;
}

void emit(const char *text)
{
	Log &l = logger();
	std::lock_guard<std::mutex> lg(l.mtx);

	if (l.echo) {
		fputs(text, stderr);
	}

	l.captured += text;

	if (l.captured.size() > kCaptureMax) {
		l.captured.erase(0, l.captured.size() - kCaptureMax);
	}
}

} // namespace

void px4_log_initialize(void)
{
}

void px4_log_modulename(int level, const char *moduleName, const char *fmt, ...)
{
	char line[1024];
	const int lvl = (level >= 0 && level <= _PX4_LOG_LEVEL_PANIC) ? level : _PX4_LOG_LEVEL_INFO;
	int n = snprintf(line, sizeof(line), "%-5s [%s] ", __px4_log_level_str[lvl], moduleName != nullptr ? moduleName : "");
	n = (n < 0) ? 0 : ((static_cast<size_t>(n) >= sizeof(line)) ? static_cast<int>(sizeof(line) - 1) : n);
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(line + n, sizeof(line) - static_cast<size_t>(n), fmt, ap);
	va_end(ap);
	const size_t len = strlen(line);

	if (len + 1 < sizeof(line)) {
		line[len] = '\n';
		line[len + 1] = '\0';

	} else {
		line[sizeof(line) - 2] = '\n';
	}

	emit(line);
}

void px4_log_raw(int level, const char *fmt, ...)
{
	(void)level;
	char text[1024];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(text, sizeof(text), fmt, ap);
	va_end(ap);
	emit(text);
}

size_t px4_standin_log_take(char *buf, size_t size)
{
	if (buf == nullptr || size == 0) {
		return 0;
	}

	Log &l = logger();
	std::lock_guard<std::mutex> lg(l.mtx);
	const size_t n = (l.captured.size() < size - 1) ? l.captured.size() : size - 1;
	memcpy(buf, l.captured.data(), n);
	buf[n] = '\0';
	l.captured.erase(0, n);
	return n;
}

void px4_standin_log_echo(int on)
{
	Log &l = logger();
	std::lock_guard<std::mutex> lg(l.mtx);
	l.echo = (on != 0);
}

namespace px4_standin
{

void log_reset()
{
	Log &l = logger();
	std::lock_guard<std::mutex> lg(l.mtx);
	l.captured.clear();
}

} // namespace px4_standin
