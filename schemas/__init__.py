"""ScoutMap shared data model: messages, codec, keys, cell statistics, geometry."""
