/*
 * events::send(event_s &): as PX4's src/lib/events/events.cpp @ 0290a619e1612dc01681292f8d083432fedead4b
 * does it: the time stamp, the next sequence number (from initial_event_sequence, wrapping) and
 * a publication on the event topic, advertised on first use with the message's queue length.
 * The advertisement is forgotten at px4_standin_reset (a reset hook). The event topic's metadata
 * (uORB/topics/topics.cpp) is referenced weakly: a program linked without the topic definitions
 * (the runtime's own checks, which send no events) links, and an event sent there is dropped.
 * Not PX4 code.
 */
#include <drivers/drv_hrt.h>
#include <px4_platform_common/events.h>
#include <sim/px4_standin_sim.h>
#include <uORB/uORB.h>

#include <mutex>

#pragma weak __orb_event

static std::mutex g_event_mutex;
static orb_advert_t g_event_pub = nullptr;
static uint16_t g_event_sequence = events::initial_event_sequence;

static void events_reset()
{
	std::lock_guard<std::mutex> lg(g_event_mutex);
	g_event_pub = nullptr;
	g_event_sequence = events::initial_event_sequence;
}

namespace events
{

void send(event_s &event)
{
	const orb_metadata *volatile meta = ORB_ID(event);   /* volatile: the weak reference may be null */

	if (meta == nullptr) {
		return;
	}

	px4_standin_register_reset_hook(events_reset);   /* once: it ignores a hook it holds */
	event.timestamp = hrt_absolute_time();
	std::lock_guard<std::mutex> lg(g_event_mutex);
	event.event_sequence = ++g_event_sequence;

	if (g_event_pub != nullptr) {
		orb_publish(meta, g_event_pub, &event);

	} else {
		g_event_pub = orb_advertise_queue(meta, &event, event_s::ORB_QUEUE_LENGTH);
	}
}

} // namespace events
