/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
namespace px4
{
template <typename T> class atomic
{
public:
	atomic() = default;
	explicit atomic(T value);
	T load() const;
	void store(T value);
};
} // namespace px4
