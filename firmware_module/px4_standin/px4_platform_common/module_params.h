/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
namespace px4
{
namespace params
{
enum { PMPC_EN, PMPC_MASS, PMPC_LEN, PMPC_THR_HOV, PMPC_WP_SRC, PMPC_POS_TOUT, PMPC_ATT_TOUT, PMPC_HOLD_T };
} // namespace params
} // namespace px4

template <int P> class ParamFloat
{
public:
	float get() const;
};
template <int P> class ParamInt
{
public:
	int get() const;
};
template <int P> class ParamBool
{
public:
	bool get() const;
};

class ModuleParams
{
public:
	explicit ModuleParams(ModuleParams *parent);
	virtual ~ModuleParams() = default;
	void updateParams();
};

/* (Type) name, (Type) name, ... -> Type name; Type name; ... (up to 10) */
#define SP_STUB_DECL(type) type
#define SP_STUB_1(a) SP_STUB_DECL a;
#define SP_STUB_2(a, ...) SP_STUB_DECL a; SP_STUB_1(__VA_ARGS__)
#define SP_STUB_3(a, ...) SP_STUB_DECL a; SP_STUB_2(__VA_ARGS__)
#define SP_STUB_4(a, ...) SP_STUB_DECL a; SP_STUB_3(__VA_ARGS__)
#define SP_STUB_5(a, ...) SP_STUB_DECL a; SP_STUB_4(__VA_ARGS__)
#define SP_STUB_6(a, ...) SP_STUB_DECL a; SP_STUB_5(__VA_ARGS__)
#define SP_STUB_7(a, ...) SP_STUB_DECL a; SP_STUB_6(__VA_ARGS__)
#define SP_STUB_8(a, ...) SP_STUB_DECL a; SP_STUB_7(__VA_ARGS__)
#define SP_STUB_9(a, ...) SP_STUB_DECL a; SP_STUB_8(__VA_ARGS__)
#define SP_STUB_10(a, ...) SP_STUB_DECL a; SP_STUB_9(__VA_ARGS__)
#define SP_STUB_N(_1, _2, _3, _4, _5, _6, _7, _8, _9, _10, N, ...) SP_STUB_##N
#define DEFINE_PARAMETERS(...) SP_STUB_N(__VA_ARGS__, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1)(__VA_ARGS__)
