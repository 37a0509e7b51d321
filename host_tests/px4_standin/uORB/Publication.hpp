/*
 * uORB/Publication.hpp as PX4 main declares it
 * (platforms/common/uORB/Publication.hpp@04aad0ddb1000330ff5d70888825e54680bb05cc), without the
 * ORB_ID constructors (the topic is kept as its metadata pointer): Publication<T, ORB_QSIZE>
 * advertises on first publish with a queue of ORB_QSIZE (T::ORB_QUEUE_LENGTH if the message defines
 * it, else 1), and a queue-1 publication unadvertises when destroyed.
 * Written for this project, not PX4 code.
 */
#pragma once

#include <px4_platform_common/defines.h>

#include <uORB/uORB.h>
#include "uORBManager.hpp"

namespace uORB
{

/** the queue length of a message struct (T::ORB_QUEUE_LENGTH, else 1) */
template <typename U> class DefaultQueueSize
{
private:
	template <typename T>
	static constexpr uint8_t get_queue_size(decltype(T::ORB_QUEUE_LENGTH) *)
	{
		return T::ORB_QUEUE_LENGTH;
	}

	template <typename T> static constexpr uint8_t get_queue_size(...)
	{
		return 1;
	}

public:
	static constexpr unsigned value = get_queue_size<U>(nullptr);
};

/** base class holding the topic and the advertisement handle */
class PublicationBase
{
public:

	bool advertised() const { return _handle != nullptr; }

	bool unadvertise() { return (Manager::orb_unadvertise(_handle) == PX4_OK); }

	const orb_metadata *get_topic() const { return _meta; }

protected:

	PublicationBase(const orb_metadata *meta) : _meta(meta) {}

	~PublicationBase()
	{
		if (_handle != nullptr) {
			// don't automatically unadvertise queued publications (eg vehicle_command)
			if (Manager::orb_get_queue_size(_handle) == 1) {
				unadvertise();
			}
		}
	}

	orb_advert_t _handle{nullptr};
	const orb_metadata *_meta;
};

/** uORB publication wrapper class */
template<typename T, uint8_t ORB_QSIZE = DefaultQueueSize<T>::value>
class Publication : public PublicationBase
{
public:

	/**
	 * @param meta The uORB metadata (usually from the ORB_ID() macro) for the topic.
	 */
	Publication(const orb_metadata *meta) : PublicationBase(meta) {}

	bool advertise()
	{
		if (!advertised()) {
			_handle = orb_advertise_queue(get_topic(), nullptr, ORB_QSIZE);
		}

		return advertised();
	}

	/** publish the struct */
	bool publish(const T &data)
	{
		if (!advertised()) {
			advertise();
		}

		return (Manager::orb_publish(get_topic(), _handle, &data) == PX4_OK);
	}
};

/** the publication class with data embedded */
template<typename T>
class PublicationData : public Publication<T>
{
public:
	PublicationData(const orb_metadata *meta) : Publication<T>(meta) {}

	T	&get() { return _data; }
	void	set(const T &data) { _data = data; }

	// Publishes the embedded struct.
	bool	update() { return Publication<T>::publish(_data); }
	bool	update(const T &data)
	{
		_data = data;
		return Publication<T>::publish(_data);
	}

private:
	T _data{};
};

} // namespace uORB
