/*
 * px4_platform_common/events.h: the part of PX4's events interface the payload_mpc module uses,
 * with PX4's declarations, written for this project (not PX4 code). Read in:
 *   platforms/common/include/px4_platform_common/events.h @ 1357b10ee3395d741ab928435adddac7be0f060f
 *     (namespace events: send(event_s &), ID(name) = (0xffffff & FNV-1a-32(name)) | 1 << 24 (the
 *     autopilot component), send(id, log_levels, message[, args...]) filling an event_s with
 *     log_levels = internal << 4 | external, and CONSOLE_PRINT_EVENT, off in PX4 by an #if 0, on
 *     here: the stand-in's log shows each event, "Event 0x<id>: <message>", so that the host tests
 *     can see it was sent);
 *   libevents' generated header that PX4 includes as <events/events_generated.h>
 *     (mavlink/libevents libs/cpp/generated/events_generated.h @ 40970fb3cf752e12d5a47d4ce368995a4e2461bd:
 *     enum class LogLevel / LogLevelInternal : uint8_t, Emergency 0 ... Debug 7, Protocol 8,
 *     Disabled 9; Log, LogInternal aliases; struct LogLevels, implicit from a Log (internal = the
 *     same level) or from {Log, LogInternal});
 *   msg/Event.msg @ da46c3ae227cdd66f01c4a110be18c8b4033e85f (the event topic: id, event_sequence,
 *     arguments[25], log_levels); src/lib/events/events.cpp @ 0290a619e1612dc01681292f8d083432fedead4b
 *     (send stamps the time and the next sequence number and publishes on ORB_ID(event), advertised
 *     with the message's queue length): the stand-in's runtime/events.cpp.
 * Arguments: the module sends none, so the variadic form is not declared.
 */
#pragma once

#include <px4_platform_common/log.h>
#include <uORB/topics/event.h>

#include <stdint.h>

#define CONSOLE_PRINT_EVENT(log_level, id, str) PX4_INFO_RAW("Event 0x%08" PRIx32 ": %s\n", id, str)

namespace events
{

enum class LogLevel : uint8_t {
	Emergency = 0,
	Alert = 1,
	Critical = 2,
	Error = 3,
	Warning = 4,
	Notice = 5,
	Info = 6,
	Debug = 7,
	Protocol = 8,
	Disabled = 9,
	Count
};

enum class LogLevelInternal : uint8_t {
	Emergency = 0,
	Alert = 1,
	Critical = 2,
	Error = 3,
	Warning = 4,
	Notice = 5,
	Info = 6,
	Debug = 7,
	Protocol = 8,
	Disabled = 9,
	Count
};

using Log = LogLevel;
using LogInternal = LogLevelInternal;

struct LogLevels {
	LogLevels() {}
	LogLevels(Log external_level) : external(external_level), internal(static_cast<LogInternal>(external_level)) {}
	LogLevels(Log external_level, LogInternal internal_level) : external(external_level), internal(internal_level) {}

	Log external{Log::Info};
	LogInternal internal{LogInternal::Info};
};

namespace util
{
/* 32-bit FNV-1a, evaluated at compile time */
inline constexpr uint32_t hash_32_fnv1a_const(const char *const str, const uint32_t value = 0x811c9dc5u) noexcept
{
	return (str[0] == '\0') ? value : hash_32_fnv1a_const(&str[1], (value ^ uint32_t(static_cast<uint8_t>(str[0]))) * 0x1000193u);
}
} // namespace util

/** publish an event (runtime/events.cpp) */
void send(event_s &event);

/** the ID of an event from its name: the autopilot component's (1 << 24) with the name's hash */
template<unsigned N>
constexpr uint32_t ID(const char (&name)[N])
{
	return (0xffffffu & util::hash_32_fnv1a_const(name)) | (1u << 24);
}

inline void send(uint32_t id, const LogLevels &log_levels, const char *message)
{
	event_s e{};
	e.log_levels = static_cast<uint8_t>((static_cast<uint8_t>(log_levels.internal) << 4) | static_cast<uint8_t>(log_levels.external));
	e.id = id;
	CONSOLE_PRINT_EVENT(e.log_levels, e.id, message);
	send(e);
}

static constexpr uint16_t initial_event_sequence = 65535 - 10;

} // namespace events
