/*
 * uORB/uORBManager.hpp: the static part of PX4 main's uORB::Manager that the Subscription,
 * Publication and callback classes use (platforms/common/uORB/uORBManager.hpp@089afb0915460c7768ea0e3ee1dad5a93c20ab5e),
 * implemented by the stand-in's in-process broker (runtime/uorb.cpp). A node is identified by its
 * metadata pointer instead of PX4's ORB_ID enum; only instance 0 of a topic exists.
 * Written for this project, not PX4 code.
 */
#pragma once

#include <stdint.h>
#include <uORB/uORB.h>

namespace uORB
{

class SubscriptionCallback;

class Manager
{
public:
	/** the node of a topic (nullptr while the topic does not exist: nobody advertised or subscribed to it
	 *  with the C API); *initial_generation lets a new subscriber read the latest message */
	static void *orb_add_internal_subscriber(const struct orb_metadata *meta, uint8_t instance, unsigned *initial_generation);

	static void orb_remove_internal_subscriber(void *node_handle);

	static uint8_t orb_get_queue_size(const void *node_handle);

	/** copy the message after `generation` (the latest one for a queue of 1; the oldest one still
	 *  queued if the reader fell behind) and advance `generation`; false if nothing was published,
	 *  or (only_if_updated) nothing new */
	static bool orb_data_copy(void *node_handle, void *dst, unsigned &generation, bool only_if_updated);

	static bool register_callback(void *node_handle, SubscriptionCallback *callback_sub);

	static void unregister_callback(void *node_handle, SubscriptionCallback *callback_sub);

	static uint8_t orb_get_instance(const void *node_handle);

	/** number of messages published after `last_generation` */
	static unsigned updates_available(const void *node_handle, unsigned last_generation);

	static bool is_advertised(const void *node_handle);

	static int orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data);

	static int orb_unadvertise(orb_advert_t handle);

	static int orb_exists(const struct orb_metadata *meta, int instance);
};

} // namespace uORB
