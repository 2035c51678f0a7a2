"""Reading runs back: results, the report and its plots and tables, the check, precision."""
