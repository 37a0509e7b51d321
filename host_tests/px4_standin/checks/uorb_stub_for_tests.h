/* TEST-ONLY: what the stub in uorb_stub_for_tests.cpp recorded. */
#pragma once
#include <uORB/topics/parameter_update.h>
#include <vector>

std::vector<parameter_update_s> stub_published();
int stub_advertise_calls();
int stub_wrong_calls();
