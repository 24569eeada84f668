"""Remote policies over WebSocket (protocol version 1, docs/remote-protocol.md).

- `protocol`: msgpack frames with numpy arrays as plain maps (never pickle),
  message schemas and their checks;
- `client`: `RemotePolicy`, a `Policy` whose answers come from a server;
- `server`: `serve_policy` / `PolicyServer`, which serve any registered policy
  and batch calls that arrive together from several clients;
- `shm`: the optional same-host fast path (arrays in shared memory, only
  references on the socket).

Importing this package imports neither websockets nor msgpack.
"""
