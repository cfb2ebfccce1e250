"""Fleet state shared by the dispatcher, repositioner and replay client.

`protocol.FleetStore` is the contract; `memory.MemoryFleetStore` and
`redis_store.RedisFleetStore` keep it. Import the Redis store from its module (only it needs
redis).
"""
