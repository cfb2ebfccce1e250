"""Fleet state shared by the dispatcher, repositioner and replay client.

`protocol.FleetStore` is the contract; `memory.MemoryFleetStore` and
`redis_store.RedisFleetStore` keep it. Import the Redis store from its module: only it and
the modules it is made of (`redis_tx`, `redis_cache`; `redis_codec` does not) import redis.
"""
