/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
struct orb_metadata {
	const char *o_name;
};
#define ORB_DECLARE(name) extern const struct orb_metadata __orb_##name
#define ORB_ID(name) (&__orb_##name)
