# morphnet-pipeline launcher=local (default): every stage on this machine (shards as local processes).
name: local
