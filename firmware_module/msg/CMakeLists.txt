# Custom uORB messages of the external module location.
set(config_msg_list_external
    PayloadWaypoints.msg
    PayloadMpcStatus.msg
    PARENT_SCOPE
)
