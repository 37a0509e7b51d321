/* STAND-IN for PX4's platforms/common/uORB/uORB.h (see ../README.md). Written for this project from
 * PX4's declarations; the functions are implemented by the stand-in's uORB runtime, not here.
 *
 * Sources (PX4-Autopilot, file @ commit as the search index holds it):
 *  - struct orb_metadata, ORB_DEFINE: PX4 main since PR #22815 ("uORB: make queue size
 *    (ORB_QUEUE_LENGTH) completely static", merged 2024-03) carries the queue length in the metadata
 *    (o_queue) and the message hash (message_hash, Tools/msg/templates/uorb/msg.cpp.em @ 04737f32);
 *    the logger's field string (o_fields) moved out of the metadata. The field order o_name, o_size,
 *    o_size_no_padding, message_hash, o_id, o_queue is the one a uORB architecture document written
 *    against PX4 main gives (it links PX4's docs/en/middleware/uorb.md; the search index does not
 *    name its repository) and that third-party ports quote as the v1.17 ABI. NOT read from PX4's own
 *    uORB.h: the index's stored versions (@ f6cde8bb, @ 005f87d9) predate that PR. A real PX4 build
 *    is the check (README).
 *  - orb_id_size_t = uint16_t (uORB.h @ 005f87d9; enum class ORB_ID : orb_id_size_t in
 *    Tools/msg/templates/uorb/uORBTopics.hpp.em @ 1e944a5a).
 *  - orb_advert_t is a pointer (Publication.hpp @ 1e944a5a compares it with nullptr), subscriber
 *    handles are ints (uORB.h @ f6cde8bb, uORB.cpp @ 64928b55).
 *  - orb_advertise_queue / orb_advertise_multi_queue: declared as PX4 has them beside
 *    Publication<T, ORB_QSIZE> (platforms/common/uORB/Publication.hpp @ 04aad0dd, which the issue
 *    names); the index also holds a later Publication<T> (@ 1e944a5a) where the queue length comes
 *    from the metadata only.  The runtime takes the larger of the two.
 */
#pragma once

#include <sys/types.h>
#include <stdint.h>
#include <stdbool.h>

#ifndef __EXPORT
#define __EXPORT __attribute__((visibility("default")))
#endif

#ifndef __BEGIN_DECLS
# if defined(__cplusplus)
#  define __BEGIN_DECLS extern "C" {
#  define __END_DECLS }
# else
#  define __BEGIN_DECLS
#  define __END_DECLS
# endif
#endif

typedef uint16_t orb_id_size_t;

/**
 * Object metadata.
 */
struct orb_metadata {
	const char *o_name;			/**< unique object name */
	const uint16_t o_size;			/**< object size */
	const uint16_t o_size_no_padding;	/**< object size w/o padding at the end (for logger) */
	uint32_t message_hash;			/**< hash over all fields for message compatibility checks */
	orb_id_size_t o_id;			/**< ORB_ID enum */
	uint8_t o_queue;			/**< queue size (ORB_QUEUE_LENGTH of the message, else 1) */
};

typedef const struct orb_metadata *orb_id_t;

/**
 * Maximum number of multi topic instances. This must be <= 10 (because it's the last char of the node path)
 */
#if defined(CONSTRAINED_MEMORY)
# define ORB_MULTI_MAX_INSTANCES 4
#else
# define ORB_MULTI_MAX_INSTANCES 10
#endif

/**
 * Generates a pointer to the uORB metadata structure for a given topic
 * (declared before with ORB_DECLARE()).
 */
#define ORB_ID(_name)		&__orb_##_name

/**
 * Declare (prototype) the uORB metadata for a topic (used by code generators).
 */
#if defined(__cplusplus)
# define ORB_DECLARE(_name)		extern "C" const struct orb_metadata __orb_##_name __EXPORT
#else
# define ORB_DECLARE(_name)		extern const struct orb_metadata __orb_##_name __EXPORT
#endif

/**
 * Define (instantiate) the uORB metadata for a topic; at most one per topic.
 *
 * @param _name			The name of the topic.
 * @param _struct		The structure the topic provides.
 * @param _size_no_padding	Struct size w/o padding at the end
 * @param _message_hash		Hash over the message's fields
 * @param _orb_id_enum		ORB ID enum e.g.: ORB_ID::vehicle_status
 * @param _queue_size		Queue length of the topic
 */
#define ORB_DEFINE(_name, _struct, _size_no_padding, _message_hash, _orb_id_enum, _queue_size)	\
	const struct orb_metadata __orb_##_name = {	\
		#_name,					\
		sizeof(_struct),			\
		_size_no_padding,			\
		_message_hash,				\
		_orb_id_enum,				\
		_queue_size				\
	}; struct hack

__BEGIN_DECLS

int uorb_start(void);
int uorb_status(void);
int uorb_top(char **topic_filter, int num_filters);

/**
 * ORB topic advertiser handle.
 */
typedef void 	*orb_advert_t;

extern orb_advert_t orb_advertise(const struct orb_metadata *meta, const void *data) __EXPORT;

extern orb_advert_t orb_advertise_queue(const struct orb_metadata *meta, const void *data, unsigned int queue_size) __EXPORT;

extern orb_advert_t orb_advertise_multi(const struct orb_metadata *meta, const void *data, int *instance) __EXPORT;

extern orb_advert_t orb_advertise_multi_queue(const struct orb_metadata *meta, const void *data, int *instance,
		unsigned int queue_size) __EXPORT;

extern int orb_unadvertise(orb_advert_t handle) __EXPORT;

extern int	orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data) __EXPORT;

/**
 * Advertise as the publisher of a topic on the first call, publish afterwards.
 */
static inline int orb_publish_auto(const struct orb_metadata *meta, orb_advert_t *handle, const void *data,
				   int *instance)
{
	if (!*handle) {
		*handle = orb_advertise_multi(meta, data, instance);

		if (*handle) {
			return 0;
		}

	} else {
		return orb_publish(meta, *handle, data);
	}

	return -1;
}

extern int	orb_subscribe(const struct orb_metadata *meta) __EXPORT;

extern int	orb_subscribe_multi(const struct orb_metadata *meta, unsigned instance) __EXPORT;

extern int	orb_unsubscribe(int handle) __EXPORT;

extern int	orb_copy(const struct orb_metadata *meta, int handle, void *buffer) __EXPORT;

extern int	orb_check(int handle, bool *updated) __EXPORT;

extern int	orb_exists(const struct orb_metadata *meta, int instance) __EXPORT;

extern int	orb_group_count(const struct orb_metadata *meta) __EXPORT;

extern int	orb_set_interval(int handle, unsigned interval) __EXPORT;

extern int	orb_get_interval(int handle, unsigned *interval) __EXPORT;

/**
 * Print a topic to console. Do not call this directly, use print_message() instead.
 */
void orb_print_message_internal(const struct orb_metadata *meta, const void *data, bool print_topic_name);

__END_DECLS

/* Diverse uORB header defines */
typedef uint8_t arming_state_t;
typedef uint8_t main_state_t;
typedef uint8_t hil_state_t;
typedef uint8_t navigation_state_t;
typedef uint8_t switch_pos_t;
