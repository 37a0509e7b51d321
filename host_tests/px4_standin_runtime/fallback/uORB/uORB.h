/*
 * TEST-ONLY stand-in of uORB/uORB.h for host_tests/test_px4_standin_runtime.py, used only while
 * firmware_module/px4_standin/uORB/uORB.h (written by another part of the project) does not yet
 * declare PX4 main's orb_metadata (with o_queue) and C API. It declares what the runtime needs, as
 * PX4 main's platforms/common/uORB/uORB.h does: orb_metadata {o_name, o_size, o_size_no_padding,
 * message_hash, o_id, o_queue}, orb_advert_t = void *, int subscription handles.
 */
#pragma once

#include <sys/types.h>
#include <stdint.h>
#include <stdbool.h>

#include <visibility.h>

typedef uint16_t orb_id_size_t;

struct orb_metadata {
	const char *o_name;
	const uint16_t o_size;
	const uint16_t o_size_no_padding;
	uint32_t message_hash;
	orb_id_size_t o_id;
	uint8_t o_queue;
};

typedef const struct orb_metadata *orb_id_t;

#define ORB_ID(_name) &__orb_##_name

#if defined(__cplusplus)
#define ORB_DECLARE(_name) extern "C" const struct orb_metadata __orb_##_name __EXPORT
#else
#define ORB_DECLARE(_name) extern const struct orb_metadata __orb_##_name __EXPORT
#endif

#define ORB_DEFINE(_name, _struct, _size_no_padding, _message_hash, _orb_id_enum, _queue_size) \
	const struct orb_metadata __orb_##_name = { \
		#_name, \
		sizeof(_struct), \
		_size_no_padding, \
		_message_hash, \
		_orb_id_enum, \
		_queue_size \
	}; struct hack

typedef void *orb_advert_t;

__BEGIN_DECLS
extern orb_advert_t orb_advertise(const struct orb_metadata *meta, const void *data) __EXPORT;
extern orb_advert_t orb_advertise_queue(const struct orb_metadata *meta, const void *data, unsigned int queue_size) __EXPORT;
extern orb_advert_t orb_advertise_multi(const struct orb_metadata *meta, const void *data, int *instance) __EXPORT;
extern orb_advert_t orb_advertise_multi_queue(const struct orb_metadata *meta, const void *data, int *instance,
		unsigned int queue_size) __EXPORT;
extern int orb_unadvertise(orb_advert_t handle) __EXPORT;
extern int orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data) __EXPORT;
extern int orb_subscribe(const struct orb_metadata *meta) __EXPORT;
extern int orb_subscribe_multi(const struct orb_metadata *meta, unsigned instance) __EXPORT;
extern int orb_unsubscribe(int handle) __EXPORT;
extern int orb_copy(const struct orb_metadata *meta, int handle, void *buffer) __EXPORT;
extern int orb_check(int handle, bool *updated) __EXPORT;
extern int orb_exists(const struct orb_metadata *meta, int instance) __EXPORT;
extern int orb_group_count(const struct orb_metadata *meta) __EXPORT;
extern int orb_set_interval(int handle, unsigned interval) __EXPORT;
extern int orb_get_interval(int handle, unsigned *interval) __EXPORT;
__END_DECLS
