# The tools' logging: the console only. The log file (<output_dir>/<tool>.log) is opened by the tool itself once
# its checks pass and its output folder is held (neural_ras/cli/outputs.py), so a refused run writes nothing.
version: 1
formatters:
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stdout
root:
  level: INFO
  handlers: [console]

disable_existing_loggers: false
